"""How far the true tool tip strayed from where it was meant to be.

:class:`TipDeviation` is the seed paper's "deviation" measure, computed online
by :class:`DeviationTracker` from the simulator's ground truth (constant
memory, one sample at a time); :func:`intended_tool` is where the operator's
master arm puts the tool in the world, :func:`rotation_angle_deg` the angle of
a rotation, robust at both ends of its range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TipDeviation:
    """The tool tip's world-frame displacement from where it was at ``t_from``.

    ``d(t) = p_tip(t) − p_tip(t_ref)`` for every logged sample with
    ``t_from ≤ t ≤ t_to``, where ``t_ref`` is the first logged sample at or after
    ``t_from`` (the moment compensation engaged). Per axis (x, y, z) the RMS and
    the largest absolute value of ``d`` in cm; ``*_norm_cm`` the same for ``|d|``.
    This is the seed paper's "deviation": how far the tip wandered in the world
    while it was meant to stay put.

    With a moving master the tool is *meant* to move: ``d`` is then measured
    from where the operator puts it, ``p_tip(t) − W_ref·M(t)`` (``W_ref`` the
    true vehicle pose at ``t_ref``, ``M(t)`` the master's tool pose in the
    vehicle), less its value at ``t_ref``; for a still master this is the
    displacement above. ``orient_*_deg``: the same for the tool's orientation,
    the angle of ``R_err(t)·R_err(t_ref)ᵀ`` with ``R_err = R_tip·(W_ref·M)ᵀ``
    (for a still master: the rotation away from the held orientation), RMS and
    max in degrees.
    """

    t_from: float
    t_to: float
    samples: int
    rms_cm: tuple[float, float, float]
    max_cm: tuple[float, float, float]
    rms_norm_cm: float
    max_norm_cm: float
    orient_rms_deg: float = math.nan
    orient_max_deg: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        return {
            "t_from": self.t_from,
            "t_to": self.t_to,
            "samples": self.samples,
            "rms_cm": list(self.rms_cm),
            "max_cm": list(self.max_cm),
            "rms_norm_cm": self.rms_norm_cm,
            "max_norm_cm": self.max_norm_cm,
            "orient_rms_deg": self.orient_rms_deg,
            "orient_max_deg": self.orient_max_deg,
        }


def _triple(a: FloatArray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def rotation_angle_deg(R: FloatArray) -> FloatArray:
    """The rotation angle of each matrix in ``R`` (..., 3, 3), degrees (robust near 0 and π)."""
    # angle = atan2(|axis·sinθ|·2, trace − 1): well conditioned at both ends
    w = np.stack(
        (R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]),
        axis=-1,
    )
    s = np.linalg.norm(w, axis=-1)
    c = np.trace(R, axis1=-2, axis2=-1) - 1.0
    out: FloatArray = np.degrees(np.arctan2(s, c))
    return out


def intended_tool(
    vehicle_ref: FloatArray, master_pos: FloatArray, master_rot: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Where the operator puts the tool in the world: ``W_ref·M``.

    Position (..., 3) and rotation (..., 3, 3), for the master's tool pose ``M``
    in the vehicle and the vehicle pose ``vehicle_ref`` (6-vector).
    """
    v = np.asarray(vehicle_ref, dtype=np.float64)
    Rw: FloatArray = pin.rpy.rpyToMatrix(float(v[3]), float(v[4]), float(v[5]))
    pos: FloatArray = master_pos @ Rw.T + v[:3]
    rot: FloatArray = np.einsum("ij,...jk->...ik", Rw, master_rot)
    return pos, rot


class DeviationTracker:
    """:class:`TipDeviation` computed online, one sample at a time (constant memory)."""

    def __init__(self, t_from: float) -> None:
        self.t_from = t_from
        self._ref: FloatArray | None = None
        self._vehicle_ref: FloatArray | None = None
        self._rot_ref: FloatArray | None = None
        self._sum_sq_angle = 0.0
        self._max_angle = 0.0
        self._n = 0
        self._t_last = t_from
        self._sum_sq = np.zeros(3)
        self._max = np.zeros(3)
        self._sum_sq_norm = 0.0
        self._max_norm = 0.0

    def add(
        self,
        t: float,
        tip: FloatArray,
        rot: FloatArray | None = None,
        vehicle: FloatArray | None = None,
        master_pos: FloatArray | None = None,
        master_rot: FloatArray | None = None,
    ) -> None:
        """One sample: the tip (and, for orientation and a moving master, the tool's
        rotation, the true vehicle pose and the master's tool pose in the vehicle)."""
        if t < self.t_from:
            return
        err = np.asarray(tip, dtype=np.float64)
        err_rot = None if rot is None else np.asarray(rot, dtype=np.float64)
        if vehicle is not None and master_pos is not None and master_rot is not None:
            if self._vehicle_ref is None:
                self._vehicle_ref = np.array(vehicle, dtype=np.float64)
            p_int, r_int = intended_tool(self._vehicle_ref, master_pos, master_rot)
            err = err - p_int
            if err_rot is not None:
                err_rot = err_rot @ r_int.T
        if self._ref is None:
            self._ref = err.copy()
            self._rot_ref = None if err_rot is None else err_rot.copy()
        if err_rot is not None and self._rot_ref is not None:
            angle = float(rotation_angle_deg(err_rot @ self._rot_ref.T))
            self._sum_sq_angle += angle * angle
            self._max_angle = max(self._max_angle, angle)
        d = (err - self._ref) * 100.0
        self._n += 1
        self._t_last = t
        self._sum_sq += d * d
        np.maximum(self._max, np.abs(d), out=self._max)
        norm2 = float(d @ d)
        self._sum_sq_norm += norm2
        self._max_norm = max(self._max_norm, math.sqrt(norm2))

    @property
    def started(self) -> bool:
        return self._ref is not None

    def result(self) -> TipDeviation | None:
        """The deviation so far; None before the first sample at or after ``t_from``."""
        if self._n == 0:
            return None
        return TipDeviation(
            t_from=self.t_from,
            t_to=self._t_last,
            samples=self._n,
            rms_cm=_triple(np.sqrt(self._sum_sq / self._n)),
            max_cm=_triple(self._max),
            rms_norm_cm=math.sqrt(self._sum_sq_norm / self._n),
            max_norm_cm=self._max_norm,
            orient_rms_deg=(
                math.sqrt(self._sum_sq_angle / self._n) if self._rot_ref is not None else math.nan
            ),
            orient_max_deg=self._max_angle if self._rot_ref is not None else math.nan,
        )
