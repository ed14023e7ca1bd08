"""Periodic tasks on an injected clock, with period/lateness/compute histograms.

Also when the daemon's tasks fall due (:func:`task_phases`) and the timing record
each one keeps (:func:`task_timings`).
"""

from __future__ import annotations

import bisect
import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from orion_daemon.config.model import TaskRates
from orion_daemon.runtime.clock import Clock

STAGGER_S = 20e-6  # between the deadlines of consecutive tasks (task_phases)
#: The daemon's tasks in the order they fall due within one instant.
TASK_ORDER = ("command", "predictor", "compensation", "status", "margin")

# Log-spaced bucket edges from 1 µs to ~10 s: fine enough for p50/p99 read-outs.
_EDGES_S: tuple[float, ...] = tuple(1e-6 * 10 ** (i / 10) for i in range(71))


@dataclass
class Histogram:
    """Fixed log-spaced buckets; constant memory however long the daemon runs."""

    counts: list[int] = field(default_factory=lambda: [0] * (len(_EDGES_S) + 1))
    n: int = 0
    total: float = 0.0
    max: float = 0.0

    def add(self, x: float) -> None:
        self.counts[bisect.bisect_left(_EDGES_S, x)] += 1
        self.n += 1
        self.total += x
        self.max = max(self.max, x)

    def quantile(self, q: float) -> float:
        """Upper edge of the bucket holding quantile ``q`` (0 with no samples)."""
        if self.n == 0:
            return 0.0
        rank = max(1, math.ceil(q * self.n))
        acc = 0
        for i, c in enumerate(self.counts):
            acc += c
            if acc >= rank:
                return _EDGES_S[i] if i < len(_EDGES_S) else self.max
        return self.max

    def summary_us(self) -> dict[str, object]:
        return {
            "n": self.n,
            "mean_us": round(1e6 * self.total / self.n, 1) if self.n else 0.0,
            "p50_us": round(1e6 * self.quantile(0.5), 1),
            "p99_us": round(1e6 * self.quantile(0.99), 1),
            "max_us": round(1e6 * self.max, 1),
            "histogram_us": self.buckets_us(),
        }

    def buckets_us(self) -> list[tuple[float, int]]:
        """Non-empty buckets as ``(upper edge µs, count)``; the overflow's edge is the max."""
        out = []
        for i, c in enumerate(self.counts):
            if c:
                edge = _EDGES_S[i] if i < len(_EDGES_S) else self.max
                out.append((round(1e6 * edge, 1), c))
        return out


@dataclass
class TaskTiming:
    """What one periodic task records each tick."""

    name: str
    period_s: float
    period: Histogram = field(default_factory=Histogram)
    lateness: Histogram = field(default_factory=Histogram)
    compute: Histogram = field(default_factory=Histogram)
    overruns: int = 0
    ticks: int = 0

    def summary(self) -> dict[str, object]:
        return {
            "period_s": self.period_s,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "period": self.period.summary_us(),
            "lateness": self.lateness.summary_us(),
            "compute": self.compute.summary_us(),
        }


class GcPauses:
    """Every cyclic-GC pause of this process, timed with ``gc.callbacks``.

    The collector runs on whichever thread allocates when a threshold trips, so
    on the loop thread a pause delays whatever tick is running: its length is a
    direct bound on the jitter it adds to the control path (``status``'s ``gc``).
    """

    def __init__(self) -> None:
        self.pause = Histogram()
        self.collections = [0, 0, 0]
        self._t0 = 0.0

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        self.pause.add(time.perf_counter() - self._t0)
        self.collections[info.get("generation", 0)] += 1

    def install(self) -> None:
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)

    def remove(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def summary(self) -> dict[str, object]:
        return {
            "collections": list(self.collections),
            "frozen": gc.get_freeze_count(),
            "pause": self.pause.summary_us(),
        }


async def run_periodic(
    clock: Clock,
    timing: TaskTiming,
    tick: Callable[[float], None],
    *,
    origin: float | None = None,
    phase_s: float = 0.0,
) -> None:
    """Call ``tick(now)`` every ``timing.period_s`` on absolute deadlines, forever.

    Deadlines are ``origin + phase_s + k·period`` (``origin`` defaults to now):
    tasks given one origin and different phases never fall due at the same
    instant, so one does not wait behind another's compute (see
    :func:`task_phases`).

    A tick that ends after the next deadline counts as an overrun and the
    schedule skips the missed deadlines instead of bursting to catch up.
    """
    period = timing.period_s
    origin = (clock.now() if origin is None else origin) + phase_s
    k = 1  # deadlines are origin + k·period: no accumulated rounding, no drift
    last_start: float | None = None
    while True:
        deadline = origin + k * period
        await clock.sleep_until(deadline)
        start = clock.now()
        timing.lateness.add(max(0.0, start - deadline))
        if last_start is not None:
            timing.period.add(start - last_start)
        last_start = start
        t0 = time.perf_counter()
        tick(start)
        timing.compute.add(time.perf_counter() - t0)
        timing.ticks += 1
        k += 1
        behind = clock.now() - (origin + k * period)
        if behind > 0:
            missed = math.floor(behind / period) + 1
            timing.overruns += missed
            k += missed


def task_timings(rates: TaskRates) -> dict[str, TaskTiming]:
    """A timing record for each of the daemon's tasks, at its configured period."""
    return {
        "predictor": TaskTiming("predictor", 1.0 / rates.predictor_hz),
        "compensation": TaskTiming("compensation", 1.0 / rates.compensation_hz),
        "command": TaskTiming("command", 1.0 / rates.command_hz),
        "status": TaskTiming("status", 1.0 / rates.status_hz),
        "margin": TaskTiming("margin", 1.0 / rates.margin_hz),
    }


def task_phases(stagger: bool) -> dict[str, float]:
    """Offset of each task's deadlines from the shared origin, seconds.

    Staggered (the real daemon): the tasks fall due a few microseconds
    apart, command first, then predictor, compensation (it reads the fresh
    prediction), status and the margin walk. Ties between equal deadlines are broken by the
    loop's timer heap in no particular order, so with equal deadlines a
    command tick could wait behind the IK solve; microsecond offsets fix
    the order and still let one wake-up serve them all (offsets of a
    fraction of the period cost a wake-up per task: with no inputs, at
    SCHED_FIFO, 10 s from /proc on a busy 2-core machine, 1.8-1.9 % of one
    core against 2.2-2.7 %; ``tools/bench_realtime.py`` prints it as
    ``no_inputs``). Unstaggered (virtual time, where a
    tick takes no time, and replay, which counts ``k·period`` from the
    origin) every task falls due at ``k·period``.
    """
    return {name: (i * STAGGER_S if stagger else 0.0) for i, name in enumerate(TASK_ORDER)}
