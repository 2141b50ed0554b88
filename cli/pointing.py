"""`v2f annotate`, `v2f point`, `v2f train|bench|eval|serve pointer`: the pointing stage."""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from cli.arguments import count, port, positive, seed, writable_output
from cli.config_flags import add_config_flags, config_changes
from cli.output import add_overwrite_flag, print_json
from cli.pointer_flags import add_server_flags, client_api_key
from cli.vocabulary import add_flag

if TYPE_CHECKING:
    from cli.main import CommandGroups
    from pointing.evaluation import PointingSample

# The task-scene sampler hook. `v2f eval pointer` (without --dataset) renders fresh seeded scenes
# of every task in the chosen regions through this function of the task suite (issue 3):
#     pointing_samples(scenes: int, seed: int, regions: tuple[str, ...], distractors: bool)
#         -> Iterator[pointing.evaluation.PointingSample]
# yielding, for `scenes` scenes per task and region ("train", "ood"), a query for the target and
# (with `distractors`) one for each distractor in plain view, each with the first fixed-camera
# frame, the instruction, the ground-truth keypoint (pixel and base frame), the named object's mask
# and contact-surface mask, the other objects' mask, the depth, the camera, and
# `slots={"colour": ...}` for --instructions templates.
TASK_SCENE_SAMPLER = ("v2f.sim.tasks.pointing", "pointing_samples")
# `v2f annotate --scenes` labels such scenes from ground truth into a records JSONL through
#     scene_records(out, scenes, seed, region, distractors, on_scene) -> {"scenes", "target_records", ...}
TASK_SCENE_RECORDS = ("v2f.sim.tasks.pointing", "scene_records")


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _known_errors(handler: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Pointing's own errors (ValueError subclasses, since pointing imports nothing of v2f)
    become one line and exit status 2, like V2FError in cli/main.py."""

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        from pointing.errors import PointingError

        try:
            return handler(args)
        except PointingError as error:
            print(f"v2f: error: {error}", file=sys.stderr)
            return 2

    return run


def _add_backend_arguments(parser: argparse.ArgumentParser, serving: bool = False) -> None:
    add_flag(
        parser,
        "--pointer",
        renamed_from=("--checkpoint", "--url"),
        help="a keypoint-head checkpoint folder, a local Qwen2.5-VL folder (--pointer-backend hf), or an "
        "OpenAI-compatible pointer server (vLLM, v2f serve pointer): http://HOST:PORT or its /v1 base; "
        "default: the shipped keypoint head",
    )
    add_flag(
        parser,
        "--pointer-backend",
        renamed_from=("--backend",),
        choices=("keypoint", "hf", "http"),
        help="how --pointer is loaded (default: http for a server address, else keypoint)",
    )
    parser.add_argument("--adapter", help="LoRA adapter folder (from v2f train pointer --vlm) for --pointer-backend hf")
    # A server's own --api-key is the key it wants; the one it sends to an upstream --url is OPENAI_API_KEY.
    add_server_flags(parser, api_key=not serving)
    parser.add_argument(
        "--answer-format",
        default="embodied-r1",
        help="point format the hf/http model answers in: embodied-r1, robopoint, molmo, qwen2.5-vl",
    )


def _backend(args: argparse.Namespace) -> str:
    from pointing.pointer import is_server_address

    return args.pointer_backend or ("http" if is_server_address(args.pointer) else "keypoint")


def _pointer(args: argparse.Namespace, serving: bool = False):
    from pointing.pointer import load_pointer

    # A server's --api-key is the key its clients must send; what it sends to an upstream --url is
    # OPENAI_API_KEY alone.
    key = (os.environ.get("OPENAI_API_KEY") or None) if serving else client_api_key(args)
    backend = _backend(args)
    folder, url = (None, args.pointer) if backend == "http" else (args.pointer, None)
    return load_pointer(backend, folder, url, args.model, args.answer_format, args.adapter, api_key=key)


# -- v2f annotate -------------------------------------------------------------------------------


def _annotate_scenes(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    module, name = TASK_SCENE_RECORDS
    scene_records = getattr(importlib.import_module(module), name)
    with tqdm(total=6 * args.scenes, desc="label scenes", unit="scene", file=sys.stderr, disable=args.quiet) as bar:
        counts = scene_records(
            args.out, args.scenes, seed=args.seed, region=args.region, distractors=args.distractors, on_scene=bar.update
        )
    if args.json:
        print_json({**counts, "out": str(Path(args.out).resolve())})
    _say(
        f"labelled {counts['scenes']} {args.region} scenes into {args.out}: {counts['target_records']} target and "
        f"{counts['distractor_records']} distractor queries"
    )
    return 0


@_known_errors
def _annotate(args: argparse.Namespace) -> int:
    from pointing.annotation import auto_annotate, open_annotation_server

    if args.scenes is not None:  # replaces the file: refuse to drop someone's labels unless told
        writable_output(args.out, "--out", args.overwrite)
        return _annotate_scenes(args)
    writable_output(args.out, "--out")  # the page and --auto resume the file: only refuse what cannot be saved
    if args.dataset is None:
        raise SystemExit("v2f annotate: error: name a demonstration store, or pass --scenes N to label fresh scenes")
    if args.auto:
        count = auto_annotate(args.dataset, args.out)
        if args.json:
            print_json({"records": count, "out": str(Path(args.out).resolve())})
        _say(f"labelled {count} episodes of {args.dataset} from ground truth into {args.out}")
        return 0
    server = open_annotation_server(args.dataset, args.out, host=args.host, port=args.port)
    session = server.session
    _say(
        f"annotating {len(session)} episodes of {args.dataset} into {args.out} "
        f"({len(session.labelled())} labelled so far): open {server.url}  (Ctrl-C to stop)"
    )
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        _say(session.stop_message())
    finally:
        server.server_close()
    return 0 if session.save_error is None else 1


# -- v2f point ----------------------------------------------------------------------------------


@_known_errors
def _point(args: argparse.Namespace) -> int:
    from pointing.query import point_from_files

    answer = point_from_files(
        _pointer(args), args.image, args.instruction, args.depth, args.camera, depth_scale=args.depth_scale
    )
    if args.json:
        print_json(answer.to_json())
    for index, pixel in enumerate(answer.pixels):
        line = f"pixel ({pixel.u:.1f}, {pixel.v:.1f})"
        if answer.waypoints:
            w = answer.waypoints[index]
            line += (
                f"  base ({w.position[0]:.4f}, {w.position[1]:.4f}, {w.position[2]:.4f}) m"
                f"  normal ({w.normal[0]:.3f}, {w.normal[1]:.3f}, {w.normal[2]:.3f})"
            )
        _say(line)
    return 0


# -- v2f train pointer --------------------------------------------------------------------------


VLM_ONLY_FLAGS = ("dtype", "device", "grad_accum", "resume", "merge")
# The keypoint head's TrainConfig fields that also set the LoRA run's; its other fields have no meaning there.
SHARED_TRAIN_FIELDS = ("steps", "lr", "seed", "batch_size", "checkpoint_every", "threads")


def _train_lora(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pointing.qwen_lora import LoraConfig, lora_finetune, merge_adapter

    chosen = {"steps": args.steps, "lr": args.lr, "seed": args.seed, "batch_size": args.batch_size}
    chosen |= {"grad_accum": args.grad_accum, "checkpoint_every": args.checkpoint_every}
    chosen |= {"dtype": args.dtype, "device": args.device}
    config = LoraConfig(**{name: value for name, value in chosen.items() if value is not None})
    if args.merge:
        writable_output(args.merge, "--merge", args.overwrite)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    bar = tqdm(total=config.steps, desc="train pointer (LoRA)", file=sys.stderr, disable=args.quiet)

    def progress(step: int, loss: float) -> None:
        bar.update(step - bar.n)
        bar.set_postfix(loss=f"{loss:.3f}")

    try:
        report = lora_finetune(
            args.vlm, args.annotations, args.out, config, args.answer_format, resume=args.resume, progress=progress
        )
    except KeyboardInterrupt:
        bar.close()
        _say(f"interrupted: {args.out} holds the latest checkpoint-N, if one was taken; continue with --resume")
        return 130
    bar.close()
    figures = report.to_json()
    if args.merge:
        figures["merged"] = str(merge_adapter(args.vlm, args.out, args.merge, config.dtype).resolve())
    if args.json:
        print_json(figures)
    _say(f"saved the LoRA adapter in {args.out} (use --pointer-backend hf --pointer {args.vlm} --adapter {args.out})")
    if args.merge:
        _say(f"saved the merged model in {args.merge} (vllm serve {args.merge}, or --pointer-backend hf --pointer DIR)")
    return 0


@_known_errors
def _train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pointing.errors import PointingError
    from pointing.keypoint_training import train_config, train_pointer_from_annotations

    given = [f"--{name.replace('_', '-')}" for name in VLM_ONLY_FLAGS if getattr(args, name) not in (None, False)]
    if given and not args.vlm:
        raise PointingError(f"{', '.join(given)} train a VLM: pass --vlm QWEN_DIR, or drop them for the keypoint head")
    head_only = [f"--{name.replace('_', '-')}" for name in config_changes(args) if name not in SHARED_TRAIN_FIELDS]
    head_only += ["--init"] if args.init else []
    head_only += [f"--preset {args.preset}"] if args.preset != "default" else []  # the keypoint head's presets
    if head_only and args.vlm:
        raise PointingError(f"{', '.join(head_only)} train the keypoint head, not a VLM: drop them, or drop --vlm")
    # Before the records load or any step runs; a resumed run continues in the --out it finds.
    writable_output(args.out, "--out", None if args.vlm and args.resume else args.overwrite)
    if args.vlm:
        return _train_lora(args)

    config = train_config(args.preset, **config_changes(args))
    bar = tqdm(total=config.steps, desc="train pointer", file=sys.stderr, disable=args.quiet)

    def progress(step: int, loss: float) -> None:
        bar.update(1)
        if step % 10 == 0:
            bar.set_postfix(loss=f"{loss:.3f}")

    try:
        report = train_pointer_from_annotations(args.annotations, args.out, config, progress, init=args.init)
    except KeyboardInterrupt:
        bar.close()
        _say(
            f"interrupted: {args.out} holds the latest snapshot, if one was taken (config.json's training.snapshot "
            f"names its step); train further from it with --init {args.out}"
        )
        return 130
    bar.close()
    figures = {"out": str(Path(args.out).resolve()), **report.__dict__}
    if args.json:
        print_json(figures)
    in_mask = "n/a" if report.train_in_mask_rate is None else f"{report.train_in_mask_rate:.3f}"
    _say(
        f"saved {args.out}: {report.steps} steps in {report.seconds:.0f} s, loss {report.final_loss:.3f}, "
        f"training images: median error {report.train_median_px_error:.2f} px, in mask {in_mask}"
    )
    return 0


# -- v2f bench pointer --------------------------------------------------------------------------


@_known_errors
def _bench(args: argparse.Namespace) -> int:
    import numpy as np

    from pointing.bench import bench_pointer
    from pointing.keypoint_head import PRESETS, SHIPPED_CHECKPOINT, KeypointHead, KeypointPointer
    from pointing.records import load_rgb

    weights = "checkpoint"
    if _backend(args) == "keypoint" and args.pointer is None and not SHIPPED_CHECKPOINT.exists():
        # Latency does not depend on the weights: time the default architecture untrained.
        pointer, weights = KeypointPointer(KeypointHead(PRESETS[args.head])), f"untrained {args.head} preset"
    else:
        pointer = _pointer(args)
    image = (
        load_rgb(args.image)
        if args.image
        else np.random.default_rng(0).integers(0, 256, size=(240, 320, 3), dtype=np.uint8)
    )
    if not args.quiet:
        _say(f"[bench pointer] {args.calls} calls on a {image.shape[1]}x{image.shape[0]} image, {args.threads} threads")
    report = bench_pointer(pointer, image, args.instruction, calls=args.calls, threads=args.threads)
    figures = {**report.to_json(), "backend": _backend(args), "weights": weights}
    if args.json:
        print_json(figures)
    _say(f"median {report.median_ms:.2f} ms, p95 {report.p95_ms:.2f} ms per point call (target median <= 30 ms)")
    return 0


# -- v2f eval pointer ---------------------------------------------------------------------------


def _scene_samples(scenes: int, seed: int, regions: tuple[str, ...], distractors: bool) -> Iterator[PointingSample]:
    module_name, function_name = TASK_SCENE_SAMPLER
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name is None or not module_name.startswith(error.name):
            raise
        module = None
    sampler = getattr(module, function_name, None)
    if sampler is None:
        from pointing.errors import PointingError

        raise PointingError(
            f"this checkout has no task-scene sampler {module_name}.{function_name} (the task suite of issue 3); "
            "evaluate recorded first frames instead with --dataset STORE"
        )
    return sampler(scenes=scenes, seed=seed, regions=regions, distractors=distractors)


@_known_errors
def _eval(args: argparse.Namespace) -> int:
    from pointing.demo_store import DemoStore
    from pointing.errors import PointingError
    from pointing.evaluation import evaluate_pointer, rephraser

    if args.dataset and (args.region != "both" or not args.distractors):
        raise PointingError(
            "--region and --no-distractors choose rendered scenes; with --dataset the store's first frames are "
            "scored as recorded (their targets only): drop them, or drop --dataset"
        )
    pointer = _pointer(args)
    if args.dataset:
        store = DemoStore(args.dataset)
        samples = (store.first_frame(k).to_sample() for k in range(len(store)))
        total = len(store)
    else:
        regions = ("train", "ood") if args.region == "both" else (args.region,)
        samples, total = _scene_samples(args.scenes, args.seed, regions, args.distractors), None
    rephrase = None
    if args.instructions:
        try:
            phrasings = json.loads(Path(args.instructions).read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise PointingError(f"{args.instructions}: not a JSON map from task to phrasings ({error})") from error
        if not isinstance(phrasings, dict):
            raise PointingError(f"{args.instructions}: must be a JSON object mapping each task to a list of phrasings")
        rephrase = rephraser(phrasings, seed=args.seed)

    from tqdm import tqdm

    bar = tqdm(total=total, desc="eval pointer", file=sys.stderr, disable=args.quiet)
    results = evaluate_pointer(pointer, samples, rephrase=rephrase, progress=lambda _: bar.update(1))
    bar.close()
    if args.json:
        print_json({"results": [r.to_json() for r in results]})
    _say(
        f"{'task':16s} {'region':6s} {'query':10s} {'in mask':>8s} {'contact':>8s} {'wrong obj':>9s} "
        f"{'px err':>8s} {'3D err mm':>10s} {'n':>5s}"
    )
    for r in results:
        error_3d = "n/a" if r.median_3d_error_m is None else f"{1000 * r.median_3d_error_m:.1f}"
        contact = "n/a" if r.contact_rate is None else f"{r.contact_rate:.3f}"
        wrong = "n/a" if r.wrong_object_rate is None else f"{r.wrong_object_rate:.3f}"
        _say(
            f"{r.task:16s} {r.region:6s} {r.query:10s} {r.in_mask_rate:8.3f} {contact:>8s} {wrong:>9s} "
            f"{r.median_px_error:8.2f} {error_3d:>10s} {r.n:5d}"
        )
    return 0


# -- v2f serve pointer --------------------------------------------------------------------------


@_known_errors
def _serve(args: argparse.Namespace) -> int:
    from pointing.server import PointerServer

    server = PointerServer(
        _pointer(args, serving=True),
        host=args.host,
        port=args.port,
        model_name=args.served_model_name,
        answer_format=args.serve_format,
        api_key=args.api_key or os.environ.get("V2F_API_KEY") or None,
    )
    names = ", ".join(repr(name) for name in server.model_names)
    key = "; every /v1 request needs its API key" if server.requires_key else ""
    _say(f"serving the {_backend(args)} pointer as {names} at {server.url}/chat/completions{key} (Ctrl-C stops)")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        _say("stopped")
    finally:
        server.server_close()
    return 0


# -- v2f dataset export-pointing ----------------------------------------------------------------


@_known_errors
def _export(args: argparse.Namespace) -> int:
    from pointing.export import export_pointing

    writable_output(args.out, "--out", args.overwrite)
    report = export_pointing(args.src, args.out, args.format, args.point_format, overwrite=args.overwrite)
    if args.json:
        print_json(report.to_json())
    _say(
        f"exported {report.samples} samples on {report.images} images ({report.skipped} records without points "
        f"skipped) as {report.layout} to {report.out} ({report.size_bytes / 1e6:.1f} MB)"
    )
    return 0


def register(commands: argparse._SubParsersAction, groups: CommandGroups) -> None:
    from pointing.formats import FORMATS
    from pointing.keypoint_head import PRESETS as HEAD_PRESETS
    from pointing.keypoint_training import TRAIN_PRESETS, TrainConfig

    export = groups["dataset"].add_parser(
        "export-pointing", help="pointing records as a TRL, LLaVA or ShareGPT (LLaMA-Factory) dataset folder"
    )
    export.add_argument("src", help="records JSONL (from v2f annotate)")
    export.add_argument("--out", required=True, help="dataset folder to write")
    export.add_argument(
        "--format",
        default="trl",
        choices=("trl", "llava", "sharegpt"),
        help="trl: prompt/completion parquet with the images embedded; llava, sharegpt: JSON, images/ and "
        "LLaMA-Factory's dataset_info.json (default trl)",
    )
    export.add_argument(
        "--point-format",
        default="embodied-r1",
        choices=sorted(FORMATS),
        help="how questions ask and answers give the points (default embodied-r1)",
    )
    add_overwrite_flag(export)
    export.add_argument("--json", action="store_true", help="print the export report as one JSON object")
    export.set_defaults(handler=_export)

    annotate = commands.add_parser(
        "annotate", help="label target points on a dataset's first frames (local web page, or --auto)"
    )
    annotate.add_argument("dataset", nargs="?", help="demonstration store (zarr, docs/dataset.md)")
    annotate.add_argument("--out", required=True, help="annotation JSONL file (created or resumed)")
    annotate.add_argument("--auto", action="store_true", help="label every episode from its ground-truth keypoint")
    annotate.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    annotate.add_argument("--port", type=port, default=8765, help="port of the page (default 8765; 0 picks a free one)")
    annotate.add_argument(
        "--scenes", type=count(1), help="instead of a store: label N fresh scenes per task from ground truth"
    )
    annotate.add_argument("--region", default="train", choices=("train", "ood"), help="with --scenes (default train)")
    annotate.add_argument("--seed", type=seed, default=0, help="with --scenes: the first scene seed (default 0)")
    annotate.add_argument(
        "--distractors",
        action="store_true",
        help="with --scenes: also ask for each distractor in the scene's region, by its colour, on the same image",
    )
    annotate.add_argument(
        "--overwrite", action="store_true", help="with --scenes: replace an existing --out (default: refuse)"
    )
    annotate.add_argument("--json", action="store_true", help="with --auto or --scenes, print the result as JSON")
    annotate.set_defaults(handler=_annotate)

    point = commands.add_parser("point", help="point at what an instruction names in an image (and deproject it)")
    point.add_argument("--image", required=True, help="RGB image file")
    point.add_argument("--instruction", required=True, help="what to point at, e.g. 'press the red bottle'")
    point.add_argument("--depth", help="aligned depth: .npy metres, or 16-bit PNG millimetres")
    point.add_argument("--camera", help="camera JSON with intrinsics (3x3) and base_from_camera (4x4)")
    point.add_argument("--depth-scale", type=positive, help="metres per depth unit (default 0.001 for integer depth)")
    _add_backend_arguments(point)
    point.add_argument("--json", action="store_true", help="print pixels (and waypoints) as one JSON object")
    point.set_defaults(handler=_point)

    train = groups["train"].add_parser("pointer", help="train the keypoint head on pointing records (JSONL)")
    train.add_argument(
        "--annotations", required=True, help="records JSONL (from v2f annotate); with --vlm also a TRL export folder"
    )
    train.add_argument("--out", required=True, help="checkpoint folder to write")
    train.add_argument("--preset", default="default", choices=sorted(TRAIN_PRESETS), help="training preset")
    # Every TrainConfig field; those in SHARED_TRAIN_FIELDS also set the LoRA run's (with --vlm).
    add_config_flags(
        train,
        TrainConfig,
        TRAIN_PRESETS,
        parsers={"steps": count(1), "batch_size": count(1), "lr": positive, "seed": seed, "threads": count(1)},
        choices={"head": tuple(HEAD_PRESETS)},
    )
    train.add_argument("--init", help="keypoint head checkpoint (same head preset) to train further")
    train.add_argument("--vlm", help="LoRA-fine-tune this local Qwen2.5-VL folder instead (adapter written to --out)")
    train.add_argument("--answer-format", default="embodied-r1", help="answer format the VLM learns (with --vlm)")
    vlm = train.add_argument_group("with --vlm (LoRA through TRL's SFTTrainer; --annotations may be a TRL export)")
    vlm.add_argument("--dtype", choices=("auto", "bf16", "fp32"), help="weights (default auto: the checkpoint's)")
    vlm.add_argument("--device", help="auto (default: the GPUs, else the CPU), cpu, cuda or cuda:N")
    vlm.add_argument("--grad-accum", type=count(1), help="forward passes per optimiser step (default 1)")
    vlm.add_argument("--resume", action="store_true", help="continue from the latest checkpoint-N in --out")
    vlm.add_argument("--merge", help="also write the adapter merged into the base here (a model folder vLLM serves)")
    add_overwrite_flag(train)
    train.add_argument("--json", action="store_true", help="print the training report as one JSON object")
    train.set_defaults(handler=_train)

    bench = groups["bench"].add_parser("pointer", help="latency of one point call (median_ms, p95_ms)")
    _add_backend_arguments(bench)
    bench.add_argument(
        "--head", default="default", choices=tuple(HEAD_PRESETS), help="architecture to time when no checkpoint exists"
    )
    bench.add_argument("--image", help="image to point in (default: a seeded random 320x240 image)")
    bench.add_argument("--instruction", default="press the red bottle", help="instruction to point with")
    bench.add_argument("--calls", type=count(1), default=100, help="measured calls (after 10 warm-up calls)")
    bench.add_argument("--threads", type=count(1), default=2, help="torch threads (default 2, the target machine)")
    bench.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    bench.set_defaults(handler=_bench)

    evaluate = groups["eval"].add_parser(
        "pointer",
        help="on-target, contact-surface and wrong-object rates, pixel and 3D error per task, region and query "
        "(the target, or a distractor of its kind, named) on fresh scenes (or a store)",
    )
    _add_backend_arguments(evaluate)
    evaluate.add_argument("--scenes", type=count(1), default=20, help="scenes per task and region (default 20)")
    evaluate.add_argument(
        "--region", default="both", choices=("train", "ood", "both"), help="which scenes (default both)"
    )
    evaluate.add_argument(
        "--distractors",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also ask for each distractor in plain view, by its colour (default on; --no-distractors: targets only)",
    )
    evaluate.add_argument("--seed", type=seed, default=1000, help="first scene seed (default 1000)")
    evaluate.add_argument("--instructions", help="JSON map from task to phrasings ({colour} placeholders)")
    evaluate.add_argument("--dataset", help="score a recorded store's first frames instead of rendering scenes")
    evaluate.add_argument("--json", action="store_true", help="print {'results': [...]} as one JSON object")
    evaluate.set_defaults(handler=_eval)

    serve = groups["serve"].add_parser("pointer", help="serve a pointer through an OpenAI-compatible chat API")
    _add_backend_arguments(serve, serving=True)
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=port, default=8000, help="port (default 8000)")
    add_flag(
        serve,
        "--served-model-name",
        renamed_from=("--model-name",),  # its name before vLLM's was taken
        nargs="+",
        default=["v2f-pointer"],
        help="model names to answer as (default v2f-pointer); the first answers requests naming none, others get 404",
    )
    serve.add_argument(
        "--api-key",
        help="require this key as 'Authorization: Bearer KEY' on every /v1 route (default: $V2F_API_KEY; none: open)",
    )
    serve.add_argument(
        "--serve-format", default="embodied-r1", help="point format of the answers (default embodied-r1)"
    )
    serve.set_defaults(handler=_serve)
