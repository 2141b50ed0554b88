"""`v2f bench policy --busy-cores`: the latency under a core kept busy by another process."""

import json
import os
import time

import pytest

from cli.main import main
from contact_policy.bench import busy_cores

CORES = sorted(os.sched_getaffinity(0))
needs_two_cores = pytest.mark.skipif(len(CORES) < 2, reason="keeping a core busy needs a second one free")


def _stat(pid: int) -> list[str]:
    with open(f"/proc/{pid}/stat") as file:
        return file.read().rsplit(")", 1)[1].split()  # the fields after the command name


def _cpu_seconds(pid: int) -> float:
    fields = _stat(pid)
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


@needs_two_cores
def test_a_busy_core_is_pinned_spinning_and_gone_afterwards():
    with busy_cores(1) as busy:
        assert busy.cores == CORES[-1:] and len(busy.pids) == 1
        (spinner,) = busy.pids
        assert os.sched_getaffinity(spinner) == set(busy.cores)
        time.sleep(0.5)  # past the interpreter's start-up
        start = _cpu_seconds(spinner)
        time.sleep(0.6)
        assert _cpu_seconds(spinner) - start > 0.1  # it spins (a sleeping process would take about 0)
    assert not os.path.exists(f"/proc/{spinner}")


def test_busy_cores_that_leave_none_free_are_refused_before_anything_is_built(capsys):
    argv = ["bench", "policy", "--preset", "sim", "--calls", "1", "--warmup", "1", "--no-compile", "--threads", "1"]
    assert main([*argv, "--busy-cores", str(len(CORES))]) == 2
    error = capsys.readouterr().err
    assert f"--busy-cores {len(CORES)} leaves none of the {len(CORES)} cores" in error
    assert "building the fast path" not in error


@needs_two_cores
def test_the_bench_reports_the_tail_with_a_core_busy(capsys):
    argv = ["bench", "policy", "--preset", "sim", "--calls", "2", "--warmup", "1", "--no-compile", "--threads", "1"]
    assert main([*argv, "--busy-cores", "1", "--json", "--quiet"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["busy_cores"] == 1
    assert figures["p95_over_median"] == pytest.approx(figures["p95_ms"] / figures["median_ms"], abs=0.01)


def test_threads_are_chosen_by_the_slowest_call_and_set():
    import torch

    from contact_policy.threads import choose_threads

    before = torch.get_num_threads()
    try:

        def call():  # slow on one thread, quick on two: what an idle two-core machine does
            time.sleep(0.02 if torch.get_num_threads() == 1 else 0.002)

        choice = choose_threads(call, candidates=[1, 2], calls=2)
        assert choice.threads == 2 and torch.get_num_threads() == 2
        assert choice.slowest_ms[1] > choice.slowest_ms[2]

        def stalls_on_two():  # one slow call in two at two threads: the tail decides, not the median
            stalls_on_two.calls += 1
            slow = torch.get_num_threads() == 2 and stalls_on_two.calls % 2 == 0
            time.sleep(0.03 if slow else (0.008 if torch.get_num_threads() == 1 else 0.002))

        stalls_on_two.calls = 0
        assert choose_threads(stalls_on_two, candidates=[1, 2], calls=4).threads == 1
        with pytest.raises(ValueError, match="candidates must be >= 1"):
            choose_threads(call, candidates=[0])

        prepared = []  # setup runs before every call, untimed

        def setup():
            prepared.append(1)
            time.sleep(0.03)

        choice = choose_threads(lambda: time.sleep(0.002), candidates=[1, 2], calls=3, setup=setup)
        assert len(prepared) == 2 * (1 + 3) and max(choice.slowest_ms.values()) < 25
    finally:
        torch.set_num_threads(before)


def test_a_policys_threads_are_chosen_on_its_own_chunk_and_it_is_left_reset():
    import torch
    from contact_policy_stores import tiny_config

    from contact_policy.bench import unit_normalizer
    from contact_policy.model import ForceFlow
    from contact_policy.policy import ForceFlowPolicy
    from contact_policy.threads import choose_policy_threads, thread_candidates

    before = torch.get_num_threads()
    torch.manual_seed(0)
    policy = ForceFlowPolicy(ForceFlow(tiny_config()), unit_normalizer(), compile=False)
    predicted = []
    predict = policy.predict_chunk
    policy.predict_chunk = lambda *a: predicted.append(len(policy._frames)) or predict(*a)
    try:
        choice = choose_policy_threads(policy, calls=2)
        assert sorted(choice.slowest_ms) == thread_candidates() and torch.get_num_threads() == choice.threads
        assert set(predicted) == {policy.config.obs_horizon}  # a full history each time, observed untimed
        assert len(policy._frames) == 0  # reset afterwards: the episode starts from its own handover
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize(("cores", "expected"), [(1, [1]), (2, [1, 2]), (3, [1, 2, 3]), (16, [1, 2, 8, 16])])
def test_thread_candidates_are_few_enough_to_compile_each(cores, expected):
    from contact_policy.threads import thread_candidates

    assert thread_candidates(cores) == expected


def test_threads_flag_takes_a_count_or_auto():
    import argparse

    from cli.arguments import threads

    assert threads("auto") == "auto" and threads("2") == 2
    with pytest.raises(argparse.ArgumentTypeError, match="a whole number >= 1 or 'auto'"):
        threads("0")
