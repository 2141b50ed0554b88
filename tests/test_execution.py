"""Chunk execution while the next chunk is predicted: blocking, async and real-time chunking (rtc).

A scripted policy whose rows name their chunk and row checks which row runs at every control
period for each mode and a fixed delay; a tiny real ForceFlow checks that the guided sampler
inpaints a chunk towards the previous plan through both samplers.
"""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from contact_policy_stores import one_thread, tiny_config  # noqa: F401  (one_thread is a fixture)

from contact_policy import flow
from contact_policy.model import ForceFlow
from contact_policy.normalizer import MinMax, Normalizer
from contact_policy.policy import Chunk, ChunkPrefix, ForceFlowPolicy, PolicyObservation, _reanchor
from v2f.errors import ConfigError
from v2f.geometry import Pose
from v2f.runtime.policy import Execution, PolicyController
from v2f.runtime.robot import Observation

HORIZON, EXECUTE = 16, 8


class ScriptedPolicy:
    """Chunk n's row k moves the target to x = n + k / 100 (from a tcp at the origin); records the prefixes."""

    config = SimpleNamespace(action_horizon=HORIZON, action_execute=EXECUTE)

    def __init__(self) -> None:
        self.predicted = 0
        self.observed = 0
        self.prefixes: list[ChunkPrefix | None] = []

    def predict_chunk(self, observation, prefix=None) -> Chunk:
        self.observed += 1
        self.prefixes.append(prefix)
        actions = np.zeros((HORIZON, 7))
        actions[:, 0] = self.predicted + np.arange(HORIZON) / 100
        self.predicted += 1
        return Chunk(actions, None)

    def observe(self, observation) -> None:
        self.observed += 1


def _observation() -> Observation:
    image = np.zeros((4, 4, 3), np.uint8)
    camera = SimpleNamespace()
    return Observation(
        0.0, image, np.zeros((4, 4), np.float32), image, Pose(np.zeros(3), np.array([1.0, 0, 0, 0])),
        np.zeros(6), 0.0, np.zeros(6), np.zeros(6), camera, camera,
    )  # fmt: skip


def _run(execution: Execution, periods: int) -> tuple[list[str], PolicyController, ScriptedPolicy]:
    """What ran in each period: 'n.k' for chunk n's row k, 'hold' for the last target held."""
    policy = ScriptedPolicy()
    controller = PolicyController(policy, execution=execution)
    obs, ran = _observation(), []
    for _ in range(periods):
        x = controller.act(obs).target.position[0]
        ran.append(f"{int(round(x * 100)) // 100}.{int(round(x * 100)) % 100}")
    assert policy.observed == periods  # every period reaches the policy's history
    return ran, controller, policy


def test_blocking_without_delay_is_the_plain_chunk_loop():
    ran, controller, _ = _run(Execution("blocking", 0), 20)
    assert ran == [f"0.{k}" for k in range(8)] + [f"1.{k}" for k in range(8)] + [f"2.{k}" for k in range(4)]
    assert controller.stats.idle_steps == 0


def test_blocking_holds_the_arm_for_the_inference_delay():
    ran, controller, _ = _run(Execution("blocking", 3), 22)
    first = ["0.0"] * 3  # the first chunk: the handover pose held (here the origin, which reads as 0.0)
    assert ran[:3] == first and ran[3:11] == [f"0.{k}" for k in range(8)]
    assert ran[11:14] == ["0.7"] * 3  # the last target held while chunk 1 is predicted
    assert ran[14:22] == [f"1.{k}" for k in range(8)]
    assert controller.stats.idle_steps == 6 and controller.stats.delays[:2] == [3, 3]


@pytest.mark.parametrize("mode", ["async", "rtc", "rtc-identity"])
def test_async_predicts_while_the_old_chunk_runs_and_joins_at_the_arrival_row(mode):
    ran, controller, policy = _run(Execution(mode, 3), 3 + 8 + 8)
    assert ran[3:8] == [f"0.{k}" for k in range(5)]  # prediction of chunk 1 starts at row 5 of chunk 0 ...
    assert ran[8:11] == ["0.5", "0.6", "0.7"]  # ... which runs on for the 3 steps of the delay
    assert ran[11:16] == [f"1.{k}" for k in range(3, 8)]  # chunk 1 from the row of the moment it arrived
    assert controller.stats.idle_steps == 3  # only the first chunk, before anything could run
    prefix = policy.prefixes[1]
    if mode.startswith("rtc"):
        assert prefix.start == 5 and prefix.frozen == 3 and prefix.chunk.actions[0, 0] == 0.0
        assert prefix.jacobian == (mode == "rtc")
    else:
        assert prefix is None


def test_a_delay_longer_than_the_executed_rows_freezes_every_row_that_runs_meanwhile():
    # Delay 10 > execute 8: the next prediction starts at row 1 (the earliest, execute - 1 rows ahead)
    # and 10 old rows run before the new chunk arrives: all of them are frozen, not just 7.
    ran, controller, policy = _run(Execution("rtc-identity", 10), 10 + 1 + 10 + 4)
    assert ran[10] == "0.0" and ran[11:21] == [f"0.{k}" for k in range(1, 11)]
    assert ran[21:25] == [f"1.{k}" for k in range(10, 14)]  # chunk 1 from the row of its arrival
    prefix = policy.prefixes[1]
    assert prefix.start == 1 and prefix.frozen == 10
    assert controller.stats.overruns == 0


@pytest.mark.parametrize("mode", ["async", "rtc", "rtc-identity"])
def test_a_delay_past_the_whole_chunk_is_an_overrun_not_a_crash(mode):
    # Delay 20 > horizon 16: the old chunk runs out (held, idle) and the new one arrives with every row
    # in the past; the next prediction then starts past the running chunk's end, with no plan to continue.
    ran, controller, policy = _run(Execution(mode, 20), 20 + 3 * 21)
    stats = controller.stats
    assert stats.overruns >= 2 and stats.idle_steps > 20
    assert all(p is None for p in policy.prefixes[2:])  # no rows left of the running chunk: unguided
    assert ran[-1].endswith(".15")  # a chunk taken over after an overrun runs from its last row


def test_a_measured_delay_charges_the_wall_time_of_each_prediction(monkeypatch):
    times = iter([0.0, 0.1, 1.0, 1.25])  # 100 ms, then 250 ms
    monkeypatch.setattr("v2f.runtime.policy.time.perf_counter", lambda: next(times))
    _, controller, _ = _run(Execution("async", None, control_hz=30.0), 12)
    assert controller.stats.delays == [3, 8]  # ceil(0.1 * 30), ceil(0.25 * 30)


def test_bad_execution_settings_are_named():
    with pytest.raises(ConfigError, match="unknown execution mode 'later'"):
        Execution("later")
    with pytest.raises(ConfigError, match=">= 0 control steps"):
        Execution("rtc", -1)


def test_prefix_weights_freeze_then_decay_then_free():
    w = flow.prefix_weights(16, overlap=10, frozen=3)
    assert torch.all(w[:3] == 1) and torch.all(w[10:] == 0)
    assert torch.all(w[3:10] > 0) and torch.all(w[3:10] < 1) and torch.all(w[3:9] > w[4:10])


def test_reanchoring_keeps_the_targets():
    rng = np.random.default_rng(0)
    old_anchor = np.array([0.4, 0.1, 0.3, 0.0, 1.0, 0.0, 0.0])
    new_anchor = np.array([0.41, 0.08, 0.29, *(q := rng.normal(size=4)) / np.linalg.norm(q)])
    rows = np.concatenate([rng.normal(0, 0.01, (5, 3)), rng.normal(0, 0.1, (5, 3)), rng.uniform(0, 1, (5, 1))], 1)
    moved = _reanchor(rows, old_anchor, new_anchor)
    from v2f.runtime.policy import command_from_action

    for old, new in zip(rows, moved, strict=True):
        a = command_from_action(Pose(old_anchor[:3], old_anchor[3:]), old).target
        b = command_from_action(Pose(new_anchor[:3], new_anchor[3:]), new).target
        assert np.allclose(a.position, b.position) and abs(abs(a.quaternion @ b.quaternion) - 1) < 1e-9


@pytest.fixture(scope="module")
def tiny_policy_parts():
    torch.manual_seed(0)
    config = tiny_config(action_horizon=8, action_execute=4)
    model = ForceFlow(config)
    normalizer = Normalizer(
        MinMax(-np.ones(7), np.ones(7)),
        MinMax(-0.01 * np.ones(7), 0.01 * np.ones(7)),
        MinMax(-20 * np.ones(6), 20 * np.ones(6)),
        np.array([1.0, 0.0, 0.0, 0.0]),
    )
    return model, normalizer


@pytest.mark.parametrize("jacobian", [True, False], ids=["jacobian", "identity"])
@pytest.mark.parametrize("fast", [False, True], ids=["plain", "fast"])
def test_rtc_inpaints_the_frozen_rows_towards_the_previous_plan(tiny_policy_parts, fast, jacobian):
    model, normalizer = tiny_policy_parts
    policy = ForceFlowPolicy(model, normalizer, fast=fast, compile=False)
    c = policy.config
    image = np.zeros((c.camera_height, c.camera_width, 3), np.uint8)
    obs = PolicyObservation(image, image, np.array([0.4, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0]), 0.0, np.zeros(6))
    policy.reset()
    previous = policy.predict_chunk(obs)
    planned = previous.normalized.copy()
    planned[:, :7] = np.linspace(-0.8, 0.8, 8)[:, None]  # a plan the untrained field would not produce
    previous = previous._replace(normalized=planned)
    policy.reset(seed=1)
    free = policy.predict_chunk(obs).normalized
    policy.reset(seed=1)
    guided = policy.predict_chunk(obs, ChunkPrefix(previous, start=2, frozen=3, jacobian=jacobian)).normalized
    target = planned[2:5, :7]
    assert np.abs(guided[:3, :7] - target).mean() < 0.25 * np.abs(free[:3, :7] - target).mean()
    assert np.isfinite(guided).all()


def test_warm_up_runs_every_encoder_shape_once_and_leaves_the_policy_as_it_was(tiny_policy_parts):
    model, normalizer = tiny_policy_parts
    reference = ForceFlowPolicy(model, normalizer, fast=True, compile=False)
    c = reference.config
    image = np.full((c.camera_height, c.camera_width, 3), 90, np.uint8)
    obs = PolicyObservation(image, image, np.array([0.4, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0]), 0.0, np.ones(6))
    reference.reset()
    expected = reference.predict_chunk(obs).normalized
    policy = ForceFlowPolicy(model, normalizer, fast=True, compile=False)
    encoded = []
    encode = policy.sampler.encode_images
    policy.sampler.encode_images = lambda images: encoded.append(images.shape[0]) or encode(images)
    policy.reset()
    policy.warm_up()
    assert encoded == list(range(1, c.obs_horizon + 1))  # a chunk encodes 1 to To new frames
    policy.warm_up()  # once per thread count
    assert len(encoded) == c.obs_horizon
    assert np.array_equal(policy.predict_chunk(obs).normalized, expected)  # same noise, same history


def test_boundary_jerk_measures_the_jump_at_a_switch_not_a_smooth_path():
    from v2f.runtime.policy import ExecutionStats

    smooth, jump = ExecutionStats(), ExecutionStats()
    for t in range(20):
        smooth.targets.append(np.array([0.001 * t, 0.0, 0.0]))  # 3 cm/s, no switch in the path
        jump.targets.append(np.array([0.001 * t + (0.002 if t >= 10 else 0.0), 0.0, 0.0]))  # a 2 mm jump
    smooth.switch_steps = jump.switch_steps = [11]  # step 11 runs targets[10], the new chunk's first row
    assert smooth.boundary_jerk(30.0) == pytest.approx(0.0, abs=1e-6)
    assert jump.boundary_jerk(30.0) == pytest.approx(2 * 0.002 * 30.0**3)  # a step's largest third difference: 2h
