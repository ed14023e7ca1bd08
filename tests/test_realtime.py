"""The daemon's real-time plumbing: task phases, GC pause accounting, the bench's arithmetic.

Whether the command frames actually go out on time is a measurement, not a
unit test: ``tools/bench_realtime.py`` prints it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import importlib.util

import pytest

from orion_daemon.runtime.clock import VirtualClock, precise_event_loop
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.runtime.timing import GcPauses, TaskTiming, run_periodic
from tests.harness import REPO, load_test_config, virtual_buses

_BENCH = REPO / "tools" / "bench_realtime.py"
_spec = importlib.util.spec_from_file_location("bench_realtime", _BENCH)
assert _spec is not None
assert _spec.loader is not None
bench_realtime = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_realtime)


def make_daemon(prefix: str, *, stagger: bool, command_hz: float = 100.0) -> Daemon:
    cfg = load_test_config()
    cfg = dataclasses.replace(cfg, tasks=dataclasses.replace(cfg.tasks, command_hz=command_hz))
    return Daemon(cfg, VirtualClock(), buses=virtual_buses(cfg, prefix), stagger=stagger)


@pytest.mark.parametrize("command_hz", [100.0, 500.0])
def test_staggered_tasks_fall_due_in_order_within_one_command_period(
    channel_prefix: str, command_hz: float
) -> None:
    phases = make_daemon(channel_prefix, stagger=True, command_hz=command_hz).phases()
    order = [phases[n] for n in ("command", "predictor", "compensation", "status")]
    assert order == sorted(order)
    assert len(set(order)) == 4, phases
    assert order[0] == 0.0
    assert order[-1] < 1.0 / command_hz


def test_unstaggered_tasks_share_the_deadlines_replay_counts(channel_prefix: str) -> None:
    assert set(make_daemon(channel_prefix, stagger=False).phases().values()) == {0.0}


async def test_run_periodic_ticks_at_origin_plus_phase_plus_k_periods() -> None:
    clock = VirtualClock(start=5.0)
    timing = TaskTiming("t", 0.01)
    seen: list[float] = []
    task = asyncio.ensure_future(
        run_periodic(clock, timing, seen.append, origin=5.0, phase_s=0.003)
    )
    await clock.run_until(5.05)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert seen == pytest.approx([5.013, 5.023, 5.033, 5.043], abs=1e-12)
    assert timing.overruns == 0


def test_gc_pauses_count_every_collection_while_installed() -> None:
    pauses = GcPauses()
    pauses.install()
    try:
        gc.collect()
        gc.collect(0)
    finally:
        pauses.remove()
    assert pauses.collections[2] >= 1
    assert pauses.collections[0] >= 1
    counted = pauses.pause.n
    assert counted == sum(pauses.collections)
    gc.collect()
    assert pauses.pause.n == counted  # removed: no longer called
    assert pauses.pause.max > 0.0


def test_precise_event_loop_runs_timers_and_signal_handlers() -> None:
    loop = precise_event_loop()
    try:

        async def sleeper() -> float:
            t0 = loop.time()
            await asyncio.sleep(0.0005)
            return loop.time() - t0

        assert loop.run_until_complete(sleeper()) >= 0.0005
        loop.add_signal_handler(10, lambda: None)  # SIGUSR1: a unix loop
        loop.remove_signal_handler(10)
    finally:
        loop.close()


def test_histogram_delta_quantile_counts_only_the_window() -> None:
    before = [(10.0, 90), (20.0, 10)]
    after = [(10.0, 90), (20.0, 10), (50.0, 100)]
    # In the window: 100 samples, all in the 50 µs bucket.
    assert bench_realtime.hist_delta_quantile(before, after, 0.5) == 50.0
    after2 = [(10.0, 189), (20.0, 10), (50.0, 1)]
    assert bench_realtime.hist_delta_quantile(before, after2, 0.5) == 10.0
    assert bench_realtime.hist_delta_quantile(before, after2, 0.999) == 50.0
    assert bench_realtime.hist_delta_quantile(before, before, 0.99) == 0.0
