"""Live self-scoring of a predictor against the navigation fixes that arrive later."""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence

from orion_daemon.config.schema import Invalid, check_positive
from orion_daemon.core.records import NavKind, NavSample
from orion_daemon.motion.predict.base import (
    _IS_ANGLE,
    N_AXES,
    Prediction,
    _finite,
    _malformed,
    wrap_angle,
)


def _outlier_cut(magnitudes: list[float]) -> float:
    """Six times the median residual magnitude (≈ 4σ of a normal): beyond it a
    residual is an outlier fix's, not the prediction's."""
    ordered = sorted(magnitudes)
    return 6.0 * ordered[len(ordered) // 2]


class ResidualScorer:
    """Live self-scoring: each prediction against the navigation fix that later arrives.

    Call :meth:`record` with every prediction the control loop acts on (made
    for a future time), and :meth:`score` with every navigation pose fix. A fix
    at time ``t`` is compared, axis by axis, with the recorded predictions
    linearly interpolated to ``t`` (only if two recorded predictions bracket
    ``t`` no more than ``max_match_gap_s`` apart); residual = fix − prediction
    (angles wrapped into [-π, π)). :meth:`rms` is the RMS residual per axis over
    the last ``window_s`` seconds of fix time. Memory is bounded by the
    ``maxlen`` of every deque.
    """

    def __init__(
        self,
        window_s: float = 30.0,
        *,
        max_predictions: int = 1024,
        max_residuals: int = 4096,
        max_match_gap_s: float = 0.25,
    ) -> None:
        check_positive("window_s", window_s, "a window > 0 s")
        check_positive("max_match_gap_s", max_match_gap_s, "a gap > 0 s")
        if max_predictions < 2:
            raise Invalid("max_predictions", max_predictions, "an integer >= 2")
        if max_residuals < 1:
            raise Invalid("max_residuals", max_residuals, "an integer >= 1")
        self.window_s = window_s
        self.max_match_gap_s = max_match_gap_s
        self._pred_t: deque[float] = deque(maxlen=max_predictions)
        self._pred_pose: deque[tuple[float, ...]] = deque(maxlen=max_predictions)
        # per axis (fix time, residual, fix value)
        self._res: list[deque[tuple[float, float, float]]] = [
            deque(maxlen=max_residuals) for _ in range(N_AXES)
        ]
        self._latest = -math.inf

    def reset(self) -> None:
        self._pred_t.clear()
        self._pred_pose.clear()
        for d in self._res:
            d.clear()
        self._latest = -math.inf

    def record(self, prediction: Prediction) -> None:
        """Keep a prediction; a newer one for an earlier time supersedes later entries."""
        t = prediction.t
        if not math.isfinite(t):
            return
        pt = self._pred_t
        while pt and pt[-1] >= t:
            pt.pop()
            self._pred_pose.pop()
        pt.append(t)
        self._pred_pose.append(prediction.pose)

    def score(self, sample: NavSample) -> int:
        """Score one navigation fix; returns how many axes got a residual."""
        if sample.kind is not NavKind.POSE or _malformed(sample) or not _finite(sample):
            return 0
        t = sample.t
        pt = self._pred_t
        k = bisect.bisect_left(pt, t)
        if k == len(pt):
            return 0
        t1 = pt[k]
        if t1 == t:
            k0, w = k, 0.0
        elif k == 0:
            return 0
        else:
            t0 = pt[k - 1]
            if t1 - t0 > self.max_match_gap_s:
                return 0
            k0, w = k - 1, (t - t0) / (t1 - t0)
        pose0 = self._pred_pose[k0]
        pose1 = self._pred_pose[k0 + 1] if w > 0.0 else pose0
        for i, z in zip(sample.axes, sample.values, strict=True):
            predicted = pose0[i] + w * (pose1[i] - pose0[i])
            r = wrap_angle(z - predicted) if _IS_ANGLE[i] else z - predicted
            self._res[i].append((t, r, z))
        self._latest = max(self._latest, t)
        # Residuals that have left the window never enter it again (the window
        # ends at the newest fix): a fix's work stays that of one window.
        start = self._latest - self.window_s
        for d in self._res:
            while d and d[0][0] <= start:
                d.popleft()
        # predictions older than this fix can match no later fix, keep one to bracket
        while len(pt) > 2 and pt[1] <= t:
            pt.popleft()
            self._pred_pose.popleft()
        return len(sample.axes)

    def _in_window(self, i: int) -> list[float]:
        start = self._latest - self.window_s
        return [r for (t, r, _) in self._res[i] if t > start]

    def rms(self) -> tuple[float, ...]:
        """RMS residual per pose axis over the window; ``nan`` for an axis with none."""
        out = []
        for i in range(N_AXES):
            rs = self._in_window(i)
            out.append(math.sqrt(sum(r * r for r in rs) / len(rs)) if rs else math.nan)
        return tuple(out)

    def robust_ms(self) -> tuple[float, ...]:
        """Mean square residual per axis over the window, residuals beyond six
        times the median magnitude (≈ 4σ of a normal) left out: an outlier fix
        says nothing about the prediction, a drift shows in many residuals.
        ``nan`` for an axis with none."""
        out = []
        for i in range(N_AXES):
            rs = [abs(r) for r in self._in_window(i)]
            if not rs:
                out.append(math.nan)
                continue
            cut = _outlier_cut(rs)
            kept = [r for r in rs if r <= cut]
            out.append(sum(r * r for r in kept) / len(kept))
        return tuple(out)

    def regression(self, anchor: Sequence[float]) -> tuple[tuple[float, float], ...]:
        """Per axis, the least-squares gain that best turns the predicted motion
        from ``anchor`` into the motion the fixes report, over the window:
        ``k* = Σ u·û / Σ û²`` with ``u = z − a`` (z the fix, a the anchor) and
        ``û = u − r`` (the prediction for the fix's time); the fixes whose
        residuals :meth:`robust_ms` leaves out are left out here too.
        Scaling the predicted motion by ``k`` leaves the mean square
        ``Σ(u − k·û)² / n``, least at ``k*`` and back to ``Σu² / n`` (no
        compensation) at ``2k*``. The fixes' own noise is in ``u`` alone, not in a
        prediction made before them, so it drops out of ``Σ u·û``: unlike a ratio
        of residual to motion, ``k*`` does not depend on how noisy the sensor is.
        An axis' estimate waits until its pairs span half the window: a
        filter's first seconds say little about the prediction and would
        swing ``k*``. Each axis gives ``(k*, its standard error)``;
        ``(nan, nan)`` before that, and for an axis with fewer than three pairs
        or no predicted motion.
        """
        start = self._latest - self.window_s
        out: list[tuple[float, float]] = []
        for i in range(N_AXES):
            window = [(t, r, z) for (t, r, z) in self._res[i] if t > start]
            if len(window) < 3 or self._latest - window[0][0] < 0.5 * self.window_s:
                out.append((math.nan, math.nan))
                continue
            cut = _outlier_cut([abs(r) for _, r, _ in window])
            a = anchor[i]
            us: list[float] = []
            ps: list[float] = []
            for _, r, z in window:
                if abs(r) > cut:
                    continue
                u = wrap_angle(z - a) if _IS_ANGLE[i] else z - a
                us.append(u)
                ps.append(u - r)
            up = sum(u * p for u, p in zip(us, ps, strict=True))
            pp = sum(p * p for p in ps)
            if pp <= 0.0 or len(us) < 3:
                out.append((math.nan, math.nan))
                continue
            k = up / pp
            # the slope's standard error, from the scatter about it
            left = sum((u - k * p) ** 2 for u, p in zip(us, ps, strict=True))
            out.append((k, math.sqrt(left / ((len(us) - 1) * pp))))
        return tuple(out)

    def count(self) -> tuple[int, ...]:
        """Residuals per pose axis in the window."""
        return tuple(len(self._in_window(i)) for i in range(N_AXES))
