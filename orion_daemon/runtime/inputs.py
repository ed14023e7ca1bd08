"""The daemon's inputs: the latest value and the age of every input frame.

:class:`Inputs` owns what the master arm, the arm's feedback and the navigation
last said (written by the CAN edge's record callback on the loop thread, read by
every task: latest-value handoff, no queue), when each frame ID was last
accepted, and the master's velocity estimate. It decides nothing: the daemon
reacts to what a record changed (deadman, compensation switch, arm fault).

Safety rules kept here:

* Freshness is per frame ID: a stream is fresh only while every one of its
  required frames is younger than the stream's timeout (a frame named in the
  stream's ``optional_frames`` does not count); a frame never received is stale.
* Only accepted frames refresh: the codec rejects a repeated alive counter
  before a record is made, so :meth:`Inputs.accept` never sees it. The counter
  check resyncs after the stream's timeout (:meth:`Inputs.resync`).
* The master vector used for motion is clamped into the joint limits, and the
  master's velocity estimate into the joint velocity limits.
* A wired deadman counts as released until the first MASTER_AUX says otherwise.
* A stream with ``timeout_intervals`` (shipped: navigation) has a timeout that
  follows its sender: ``min(max(timeout_s, timeout_intervals · interval),
  max_timeout_s)``, ``interval`` the median of its latest 16 frame intervals, so a
  1 Hz position sensor that loses one fix is not an outage while a 5 Hz one keeps
  ``timeout_s``.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Mapping

import numpy as np

from orion_daemon.can.codec import Codec
from orion_daemon.config.model import Config
from orion_daemon.core.records import (
    ArmFeedbackAux,
    ArmFeedbackHalf,
    MasterArmHalf,
    MasterAux,
    NavKind,
    NavSample,
    Record,
)
from orion_daemon.runtime.clock import Clock

#: Frame intervals a paced stream's timeout is measured over (their median).
PACE_INTERVALS = 16

INPUT_ROLES: Mapping[str, tuple[str, ...]] = {
    "master": ("master_a", "master_b", "master_aux"),
    "feedback": ("feedback_a", "feedback_b", "feedback_aux"),
    "nav": ("nav_pos_xy", "nav_pos_z", "nav_attitude", "nav_velocity"),
}


class Inputs:
    """Latest input values, per-frame receive times and the freshness they give."""

    def __init__(self, cfg: Config, codec: Codec, clock: Clock) -> None:
        self.codec = codec
        self.clock = clock
        self.limits = cfg.arm.joints
        self.streams = {"master": cfg.can.master, "feedback": cfg.can.feedback, "nav": cfg.can.nav}
        #: Each stream's timeout now: ``timeout_s``, or the paced one (see the module).
        self.timeouts = {name: s.timeout_s for name, s in self.streams.items()}
        #: The frames each stream's freshness needs (all but its optional ones).
        self.required = {
            stream: tuple(
                r for r in roles if codec.specs[r].name not in self.streams[stream].optional_frames
            )
            for stream, roles in INPUT_ROLES.items()
        }
        # Streams whose timeout follows their sender: role paced on -> stream, and the
        # stream's latest arrival times of that role.
        self._paced = {
            self.required[stream][0]: stream
            for stream, s in self.streams.items()
            if s.timeout_intervals > 0.0
        }
        self._arrivals: dict[str, deque[float]] = {
            stream: deque(maxlen=PACE_INTERVALS + 1) for stream in self._paced.values()
        }
        # Time of the last accepted frame of each input role (None until received).
        self.frame_t: dict[str, float | None] = {
            role: None for roles in INPUT_ROLES.values() for role in roles
        }
        self.master_q: list[float | None] = [None] * 6
        self.master_jaw: float | None = None
        self.master_comp_request = False
        self.feedback_q: list[float | None] = [None] * 6
        self.feedback_jaw: float | None = None
        self.arm_fault = 0
        self.deadman = cfg.operator.deadman
        # Unknown until the first MASTER_AUX: a wired deadman counts as released.
        self.deadman_pressed = not self.deadman.wired
        # Latest measured world->vehicle pose axes, for viewers (telemetry.sample).
        self.nav_pose: list[float | None] = [None] * 6
        self.nav_samples = 0
        self._master_prev: tuple[float, np.ndarray] | None = None  # (t, q) for a velocity
        self.master_vel = np.zeros(6)

    def _paced_arrival(self, stream: str, t: float) -> None:
        """One arrival of a paced stream's frame: its timeout from the latest intervals."""
        arrivals = self._arrivals[stream]
        if arrivals and t <= arrivals[-1]:
            return  # a repeat or a reordering: not an interval
        arrivals.append(t)
        if len(arrivals) < 3:
            return
        intervals = sorted(b - a for a, b in itertools.pairwise(arrivals))
        interval = intervals[len(intervals) // 2]
        s = self.streams[stream]
        self.timeouts[stream] = min(
            max(s.timeout_s, s.timeout_intervals * interval), s.max_timeout_s
        )

    def resync(self) -> dict[int, float]:
        """Frame ID -> the time after which its alive counter check starts afresh."""
        return {
            self.codec.frame_id(role): self.streams[stream].timeout_s
            for stream, roles in INPUT_ROLES.items()
            for role in roles
        }

    def listen(self) -> dict[str, list[str]]:
        """Bus name -> the input roles received on it."""
        listen: dict[str, list[str]] = {}
        for stream, roles in INPUT_ROLES.items():
            listen.setdefault(self.streams[stream].bus, []).extend(roles)
        return listen

    @property
    def master_names(self) -> tuple[str, ...]:
        """DBC names of the master stream's frames."""
        return tuple(self.codec.specs[r].name for r in INPUT_ROLES["master"])

    # ------------------------------------------------------------ ages
    def frame_age(self, role: str, now: float | None = None) -> float | None:
        t = self.frame_t[role]
        if t is None:
            return None
        return (self.clock.now() if now is None else now) - t

    def age(self, stream: str, now: float | None = None) -> float | None:
        """Age of the stream's stalest required frame ID (None if one was never received)."""
        ts = [self.frame_t[role] for role in self.required[stream]]
        if any(t is None for t in ts):
            return None
        oldest = min(t for t in ts if t is not None)
        return (self.clock.now() if now is None else now) - oldest

    def stale(self, stream: str, now: float | None = None) -> bool:
        a = self.age(stream, now)
        return a is None or a > self.timeouts[stream]

    def stale_frames(self, now: float | None = None) -> list[str]:
        """DBC names of the input frames missing (older than their stream's timeout)."""
        now = self.clock.now() if now is None else now
        out = []
        for stream, roles in INPUT_ROLES.items():
            for role in roles:
                a = self.frame_age(role, now)
                if a is None or a > self.timeouts[stream]:
                    out.append(self.codec.specs[role].name)
        return out

    def roles_by_name(self, names: list[str]) -> list[tuple[str, str]]:
        """(role, DBC name) of each frame named."""
        by_name = {spec.name: role for role, spec in self.codec.specs.items()}
        return [(by_name[n], n) for n in names]

    # ------------------------------------------------------------ values
    def accept(self, rec: Record) -> None:
        """Store an accepted record's values and its frame's receive time."""
        if isinstance(rec, MasterArmHalf):
            role = "master_a" if rec.first_joint == 0 else "master_b"
            self.frame_t[role] = rec.t
            self.master_q[rec.first_joint : rec.first_joint + 3] = rec.q
            if rec.first_joint == 3:
                self._note_master_velocity(rec.t)
        elif isinstance(rec, MasterAux):
            role = "master_aux"
            self.frame_t[role] = rec.t
            self.master_jaw = rec.jaw
            self.master_comp_request = rec.comp_request
        elif isinstance(rec, ArmFeedbackHalf):
            role = "feedback_a" if rec.first_joint == 0 else "feedback_b"
            self.frame_t[role] = rec.t
            self.feedback_q[rec.first_joint : rec.first_joint + 3] = rec.q
        elif isinstance(rec, ArmFeedbackAux):
            role = "feedback_aux"
            self.frame_t[role] = rec.t
            self.feedback_jaw = rec.jaw
            self.arm_fault = rec.arm_fault
        elif isinstance(rec, NavSample):
            role = _nav_role(rec)
            self.frame_t[role] = rec.t
            self.nav_samples += 1
            if rec.kind is NavKind.POSE:
                for axis, value in zip(rec.axes, rec.values, strict=True):
                    self.nav_pose[axis] = value
        else:
            return
        stream = self._paced.get(role)
        if stream is not None:
            self._paced_arrival(stream, rec.t)

    def master_vector(self) -> np.ndarray | None:
        """The master arm's joint vector clamped into the limits, or None if incomplete."""
        if None in self.master_q:
            return None
        return np.array(
            [lim.clamp(float(q)) for lim, q in zip(self.limits, self.master_q, strict=True)]  # type: ignore[arg-type]
        )

    def _note_master_velocity(self, t: float) -> None:
        """The master's joint velocity from two successive MASTER_ARM_B frames.

        The master samples its pose once per ``period_s``, and its alive counter
        admits no gap between accepted frames, so successive frames are whole
        periods apart at the sender. The receive-time interval is only rounded to
        whole periods (at least one): a frame received late, or a late one followed
        by the next back to back, jitters the receive times by up to half a period
        without changing the estimate (dividing by the raw interval read a frame
        received late as a slower master, and the next one as a faster one).
        """
        q = self.master_vector()
        if q is None:
            return
        if self._master_prev is not None:
            period = self.streams["master"].period_s
            periods = max(1, round((t - self._master_prev[0]) / period))
            v = (q - self._master_prev[1]) / (periods * period)
            vmax = np.array([lim.velocity for lim in self.limits])
            self.master_vel = np.clip(v, -vmax, vmax)
        self._master_prev = (t, q)


def _nav_role(rec: NavSample) -> str:
    if rec.kind == NavKind.VELOCITY:
        return "nav_velocity"
    return {0: "nav_pos_xy", 2: "nav_pos_z", 3: "nav_attitude"}[rec.axes[0]]
