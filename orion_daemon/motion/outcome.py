"""How much of its compensation the arm turns into stillness, per world axis, measured live.

:class:`~orion_daemon.motion.quality.AxisGain` trusts the *prediction* as far
as its residuals allow. That is not enough on its own: an arm that cannot
follow — joints at their velocity limits on a fast sea, a wrist that cannot
hold a quick roll — lags or clips the correction it is sent, and a correction
applied late can leave the tool further from where it should be than no
correction at all, even with a perfect prediction.

:class:`OutcomeGain` measures the outcome itself. At each predictor tick that
accepted a pose fix (latest fix time ``t``) it takes the vehicle pose the
predictor now estimates for ``t``, ``W = worldMvehicle(t)·vehicleMarm``, and,
from a short history kept at the compensation rate, the operator's reference
``armMtool_ref(t)``, the arm's measured tool pose ``FK(q_feedback(t))`` and
``A``, the arm base's world pose latched for that reference. In the world
frame::

    u = W·ref − A·ref          where the tool would be without compensation
    e = W·FK(q_fb) − A·ref     where it is
    c = u − e                  what the compensation achieved

per world axis x, y, z and, for the orientation, as one rotation vector
(``log3``). If a gain ``k`` instead of the present ``g`` scales what is
achieved by ``k/g``, the mean square left is ``E[(u − (k/g)·c)²]``: least at
``k* = E[u·a] / E[a²]`` with ``a = c/g`` the achievement per unit gain, and
back to ``E[u²]`` — doing nothing — at ``2·k*``. Each channel's gain targets
``min(1, margin·k*)`` with ``margin`` < 2, the rule of ``trust_margin``: full
compensation while the arm turns at least ``1/margin`` of what it is sent
into stillness, less as that share falls, never past break-even. Where the
target settles (gain = target < 1) ``E[u·c] = E[c²]/margin``, so
``E[e²] = E[u²] − (2/margin − 1)·E[c²]``: below doing nothing, by the arm's
own measurement. Below ``floor`` the gain stays at ``floor`` while that is
short of break-even (``floor < 2·k*``), so the achievement stays measurable
and the gain can come back when the sea calms; past it (an arm so late that
any correction adds to the error, ``k*`` ≤ ``floor/2``) it goes to 0, and
the channel stays uncompensated until the operator re-latches or engages
compensation again.

Not covered: compensating the position moves the wrist as well, and where
the arm cannot do both the orientation channel's gain cannot win back what
the position took. That trade is the IK's: the controller's solves are all
rate-bounded, and there the IK prices each error row against its own size
(``IkParams.bounded_orientation_weight``, motion/kinematics.py). Scaling the
position channels down for the orientation's sake was tried before that and
rejected: at the workspace edge of ``drift_loose_station`` it traded
1.3 → 7.8 cm RMS of position (x) for 4.7° → 2.0° of orientation.

A channel with (almost) nothing to correct (``MEASURABLE``) stays at full
compensation, and no target moves before the observations span half the
window (an engagement's first seconds are its transient). ``c`` does not
depend on the estimated vehicle position, only on its rotation, and the
navigation noise in ``u`` is uncorrelated with ``c``, so ``E[u·a]`` is
unbiased by it. The gains move towards their targets at no more
than ``1/fade_s`` per second.

``a = c/g`` holds only while ``g`` is steady: the arm's position at ``t``
answers the gains of a servo lag before, so while a gain falls ``c/g``
overstates the achievement per unit gain, ``k*`` reads low, and the gain
falls further (case39 of ``tools/bench_robustness.py``: x and z gains down
to 0.16 over 25–30 s, tool RMS 4.91/4.44/3.89 cm; observed only while
steady, the gains stay at 1 and the RMS is 2.33/4.11/2.08 cm).
A channel whose gain moved by more than ``STEADY_GAIN`` over the
``SETTLE_S`` before a fix is therefore not observed at that fix.

Pure math: no clock, no I/O.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from orion_daemon.motion.linalg import FloatArray
from orion_daemon.motion.quality import SlewedGains

#: Channels: world x, y, z (tool position) and the tool orientation.
N_CHANNELS = 4
ROTATION = 3
#: Seconds of compensation-rate history kept (navigation latency is up to ~0.4 s).
HISTORY_S = 2.0
#: Observations in the window before a target moves from full compensation,
#: and the least share of the window they must span (an engagement's first
#: seconds are its transient, not the arm's steady outcome).
MIN_OBSERVATIONS = 5
MIN_SPAN = 0.5
#: An arm that achieved less than this (per unit gain, RMS) of a measurable
#: correction did not move for it (stuck, or not following): no evidence
#: either way, the target is kept (m; rad).
STILL = 1e-4
#: A history entry farther than this from a fix's time is not matched to it, s.
MATCH_S = 0.1
#: The arm's position at a fix reflects the gains of up to this long before
#: (servo lag): a channel whose gain moved by more than STEADY_GAIN over it is
#: not observed, since dividing its correction by the gain of the moment would
#: read a falling gain as an arm that overshoots and drive the gain down further.
SETTLE_S = 0.5
STEADY_GAIN = 0.02
#: A channel whose full-gain correction (RMS over the window) is smaller than
#: this is left at full compensation: it is hardly asked to move, so it can
#: neither help nor hurt by more, and k* is then noise (m; rad).
MEASURABLE = (0.005, 0.005, 0.005, 0.005)


@dataclass(frozen=True, slots=True)
class _Entry:
    t: float
    q_fb: tuple[float, ...]
    reference: pin.SE3  # armMtool_ref
    latched_arm: pin.SE3  # worldMarm at the latch that reference is meant in
    gains: tuple[float, ...]  # effective gain per channel when this target went out
    sent: tuple[float, ...]  # full-gain correction per channel (world m; rotation angle, rad)


class OutcomeGain(SlewedGains):
    """Per-channel (world x, y, z, orientation) gain in [0, 1] from the arm's outcome."""

    def __init__(self, window_s: float, margin: float, floor: float, fade_s: float) -> None:
        super().__init__(N_CHANNELS, fade_s)
        self.window_s = window_s
        self.margin = margin
        self.floor = floor
        self._history: collections.deque[_Entry] = collections.deque()
        # Per channel: (t, u·a, a·a, sent²) per observation.
        self._obs: list[collections.deque[tuple[float, ...]]] = [
            collections.deque() for _ in range(N_CHANNELS)
        ]
        self.observations = 0

    @property
    def enabled(self) -> bool:
        return self.margin > 0.0

    def reset(self) -> None:
        """Full compensation and no history (a new engagement)."""
        self._history.clear()
        for obs in self._obs:
            obs.clear()
        self.reset_gains()
        self.observations = 0

    def record(
        self,
        t: float,
        q_fb: Sequence[float],
        reference: pin.SE3,
        latched_arm: pin.SE3,
        gains: Sequence[float],
        sent: Sequence[float],
    ) -> None:
        """One compensation tick at ``t``: the arm's state and what it was sent.

        ``gains``: the effective gain per channel; ``sent``: the full-gain
        correction per channel (:func:`correction_sent`).
        """
        self._history.append(
            _Entry(
                t,
                tuple(q_fb),
                reference,
                latched_arm,
                tuple(float(g) for g in gains),
                tuple(float(x) for x in sent),
            )
        )
        while self._history and self._history[0].t < t - HISTORY_S:
            self._history.popleft()

    def _at(self, t: float) -> _Entry | None:
        best: _Entry | None = None
        for entry in reversed(self._history):
            if best is None or abs(entry.t - t) < abs(best.t - t):
                best = entry
            if entry.t < t:
                break
        if best is None or abs(best.t - t) > MATCH_S:
            return None
        return best

    def observe(
        self,
        t: float,
        worldMarm: pin.SE3,
        fk: Callable[[Sequence[float]], pin.SE3],
    ) -> bool:
        """An estimate of the arm base's world pose at ``t`` (a fix's time); True if used."""
        entry = self._at(t)
        if entry is None:
            return False
        before = self._at(t - SETTLE_S)
        ref_w = entry.latched_arm * entry.reference
        unc_w = worldMarm * entry.reference
        act_w = worldMarm * fk(entry.q_fb)
        u = unc_w.translation - ref_w.translation
        e = act_w.translation - ref_w.translation
        R_ref = np.asarray(ref_w.rotation)
        u_rot = pin.log3(np.asarray(unc_w.rotation) @ R_ref.T)
        e_rot = pin.log3(np.asarray(act_w.rotation) @ R_ref.T)
        for i in range(N_CHANNELS):
            g = entry.gains[i]
            if g < 0.5 * self.floor:
                continue  # (nearly) nothing was sent: nothing to measure
            if before is not None and abs(before.gains[i] - g) > STEADY_GAIN:
                continue  # the arm still answers an earlier gain
            sent2 = entry.sent[i] ** 2
            if i == ROTATION:
                ui = u_rot
                ai = (u_rot - e_rot) / g
                self._push(i, t, float(ui @ ai), float(ai @ ai), sent2)
            else:
                ci = float(u[i] - e[i]) / g
                self._push(i, t, float(u[i]) * ci, ci * ci, sent2)
        self.observations += 1
        self._retarget()
        return True

    def _push(self, i: int, t: float, ua: float, aa: float, sent2: float) -> None:
        obs = self._obs[i]
        obs.append((t, ua, aa, sent2))
        while obs and obs[0][0] < t - self.window_s:
            obs.popleft()

    def _enough(self, obs: collections.deque[tuple[float, ...]]) -> bool:
        return len(obs) >= MIN_OBSERVATIONS and obs[-1][0] - obs[0][0] >= MIN_SPAN * self.window_s

    def _retarget(self) -> None:
        for i, obs in enumerate(self._obs):
            if not self._enough(obs):
                continue
            ua = sum(o[1] for o in obs)
            aa = sum(o[2] for o in obs)
            if sum(o[3] for o in obs) < len(obs) * MEASURABLE[i] ** 2:
                self._target[i] = 1.0
                continue
            if not (math.isfinite(ua) and aa > len(obs) * STILL**2 and math.isfinite(aa)):
                continue  # the arm did (next to) nothing of it: no evidence either way
            k_star = ua / aa
            if self.margin * k_star >= self.floor:
                target = min(1.0, self.margin * k_star)
            elif 2.0 * k_star > self.floor:
                target = self.floor  # still short of break-even
            else:
                target = 0.0  # any compensation here does harm
            self._target[i] = target


def correction_sent(goal: pin.SE3, reference: pin.SE3, worldRarm: FloatArray) -> list[float]:
    """What ``goal`` does to ``reference`` per channel: world x, y, z (m), rotation angle (rad)."""
    delta_w = worldRarm @ (np.asarray(goal.translation) - np.asarray(reference.translation))
    angle = float(
        np.linalg.norm(pin.log3(np.asarray(goal.rotation) @ np.asarray(reference.rotation).T))
    )
    return [float(delta_w[0]), float(delta_w[1]), float(delta_w[2]), angle]


def scale_goal(
    goal: pin.SE3, reference: pin.SE3, worldRarm: FloatArray, gains: Sequence[float]
) -> pin.SE3:
    """``goal`` moved back towards ``reference`` (both in the arm frame) per world channel.

    The position offset ``goal − reference`` is scaled per world axis by
    ``gains[0:3]``, the rotation ``goal·reference⁻¹`` along its own axis by
    ``gains[3]``: all 1 gives ``goal``, all 0 ``reference``.
    """
    p_ref = np.asarray(reference.translation)
    delta_w = worldRarm @ (np.asarray(goal.translation) - p_ref)
    g = np.array(gains[0:3], dtype=np.float64)
    p = p_ref + worldRarm.T @ (g * delta_w)
    R_ref = np.asarray(reference.rotation)
    g_rot = float(gains[ROTATION])
    if g_rot >= 1.0:
        R = np.asarray(goal.rotation)
    else:
        R = pin.exp3(g_rot * pin.log3(np.asarray(goal.rotation) @ R_ref.T)) @ R_ref
    return pin.SE3(R, p)


def twist_scale(worldRarm: FloatArray, gains: Sequence[float]) -> FloatArray:
    """6×6 map of an arm-frame tool twist ``(v, ω)`` matching :func:`scale_goal`."""
    S = np.zeros((6, 6), dtype=np.float64)
    S[0:3, 0:3] = worldRarm.T @ np.diag(np.asarray(gains[0:3], dtype=np.float64)) @ worldRarm
    S[3:6, 3:6] = float(gains[ROTATION]) * np.eye(3)
    return S


def rounded(values: Sequence[float]) -> list[float]:
    return [round(v, 4) if math.isfinite(v) else v for v in values]


__all__ = [
    "N_CHANNELS",
    "OutcomeGain",
    "correction_sent",
    "rounded",
    "scale_goal",
    "twist_scale",
]
