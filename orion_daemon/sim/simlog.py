"""What the simulator logs: ground truth and its own traffic, as growing tables.

:class:`SimTables` is the simulator's writing side (one float row per truth
sample, nav fix, DVL sample and accepted command half, amortised O(1) append);
:class:`SimLog` the reading side, the same tables as named numpy arrays in
scenario time and SI units, to compare, save (``np.savez``) or write as CSV.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class _Rows:
    """A growable float table (amortised O(1) append, bounded overhead per row)."""

    def __init__(self, width: int, capacity: int = 1024) -> None:
        self._data = np.empty((capacity, width), dtype=np.float64)
        self._n = 0

    def append(self, row: Sequence[float]) -> None:
        if self._n == len(self._data):
            grown = np.empty((2 * len(self._data), self._data.shape[1]), dtype=np.float64)
            grown[: self._n] = self._data
            self._data = grown
        self._data[self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def array(self) -> FloatArray:
        return self._data[: self._n].copy()


def _cols(spec: Sequence[tuple[str, int]]) -> dict[str, slice]:
    out: dict[str, slice] = {}
    i = 0
    for name, width in spec:
        out[name] = slice(i, i + width)
        i += width
    return out


_TRUTH = _cols(
    [
        ("t", 1),
        ("vehicle_pose", 6),
        ("q_true", 6),
        ("q_measured", 6),
        ("q_setpoint", 6),
        ("q_master", 6),
        ("jaw", 1),
        ("tool_pos", 3),
        ("tool_rot", 9),
        ("master_tool_pos", 3),
        ("master_tool_rot", 9),
        ("cmd_mode", 1),
        ("holding", 1),
    ]
)
_CMD = _cols([("t", 1), ("q", 6)])
_FIX = _cols([("t_measured", 1), ("t_sent", 1), ("position", 3), ("attitude", 3), ("outlier", 1)])
_DVL = _cols([("t_measured", 1), ("t_sent", 1), ("velocity", 3)])


def _width(cols: Mapping[str, slice]) -> int:
    return max(int(s.stop) for s in cols.values())


@dataclass(frozen=True)
class SimLog:
    """Ground truth and what the simulator sent, as numpy arrays (scenario time, SI units).

    Truth series, one row per sample at the log rate (N rows): ``t`` (N,),
    ``vehicle_pose`` (N, 6) world ``(x, y, z, roll, pitch, yaw)``, ``q_true``
    (N, 6) link angles, ``q_measured`` (N, 6) the telemetry value at that time,
    ``q_setpoint`` (N, 6) what the servos follow, ``q_master`` (N, 6) the
    operator's master arm, ``jaw`` (N,), ``tool_pos`` (N, 3) and ``tool_rot``
    (N, 3, 3) the true tool pose in the world, ``cmd_mode`` (N,) the mode field of
    the last accepted command (-1: none yet), ``holding`` (N,) the plant's
    watchdog hold, ``master_tool_pos`` (N, 3) and ``master_tool_rot`` (N, 3, 3)
    the master's tool pose in the (true) vehicle frame.

    Commands as received (C rows, one per accepted command half): ``cmd_t``
    (C,) receive time, ``cmd_q`` (C, 6) the full joint command after applying
    that half.

    Navigation as sent (M pose fixes, K DVL samples): ``fix_t_measured``,
    ``fix_t_sent`` (M,), ``fix_position`` (M, 3), ``fix_attitude`` (M, 3) wrapped
    as on the wire, ``fix_outlier`` (M,) corrupted on purpose; ``dvl_t_measured``,
    ``dvl_t_sent`` (K,), ``dvl_velocity`` (K, 3) in the vehicle frame.
    """

    joint_names: tuple[str, ...]
    t: FloatArray
    vehicle_pose: FloatArray
    q_true: FloatArray
    q_measured: FloatArray
    q_setpoint: FloatArray
    q_master: FloatArray
    jaw: FloatArray
    tool_pos: FloatArray
    tool_rot: FloatArray
    master_tool_pos: FloatArray
    master_tool_rot: FloatArray
    cmd_mode: NDArray[np.int64]
    holding: NDArray[np.bool_]
    fix_t_measured: FloatArray
    fix_t_sent: FloatArray
    fix_position: FloatArray
    fix_attitude: FloatArray
    fix_outlier: NDArray[np.bool_]
    dvl_t_measured: FloatArray
    dvl_t_sent: FloatArray
    dvl_velocity: FloatArray
    cmd_t: FloatArray
    cmd_q: FloatArray

    @classmethod
    def from_tables(
        cls,
        joint_names: tuple[str, ...],
        truth: FloatArray,
        fixes: FloatArray,
        dvl: FloatArray,
        commands: FloatArray,
    ) -> SimLog:
        def col(table: FloatArray, cols: Mapping[str, slice], name: str) -> FloatArray:
            out: FloatArray = table[:, cols[name]]
            return out[:, 0] if out.shape[1] == 1 else out

        return cls(
            joint_names=joint_names,
            t=col(truth, _TRUTH, "t"),
            vehicle_pose=col(truth, _TRUTH, "vehicle_pose"),
            q_true=col(truth, _TRUTH, "q_true"),
            q_measured=col(truth, _TRUTH, "q_measured"),
            q_setpoint=col(truth, _TRUTH, "q_setpoint"),
            q_master=col(truth, _TRUTH, "q_master"),
            jaw=col(truth, _TRUTH, "jaw"),
            tool_pos=col(truth, _TRUTH, "tool_pos"),
            tool_rot=col(truth, _TRUTH, "tool_rot").reshape(-1, 3, 3),
            master_tool_pos=col(truth, _TRUTH, "master_tool_pos"),
            master_tool_rot=col(truth, _TRUTH, "master_tool_rot").reshape(-1, 3, 3),
            cmd_mode=col(truth, _TRUTH, "cmd_mode").astype(np.int64),
            holding=col(truth, _TRUTH, "holding") > 0.5,
            fix_t_measured=col(fixes, _FIX, "t_measured"),
            fix_t_sent=col(fixes, _FIX, "t_sent"),
            fix_position=col(fixes, _FIX, "position"),
            fix_attitude=col(fixes, _FIX, "attitude"),
            fix_outlier=col(fixes, _FIX, "outlier") > 0.5,
            dvl_t_measured=col(dvl, _DVL, "t_measured"),
            dvl_t_sent=col(dvl, _DVL, "t_sent"),
            dvl_velocity=col(dvl, _DVL, "velocity"),
            cmd_t=col(commands, _CMD, "t"),
            cmd_q=col(commands, _CMD, "q"),
        )

    def arrays(self) -> dict[str, NDArray[Any]]:
        """Every array field by name (for comparisons and saving with ``np.savez``)."""
        return {k: v for k, v in vars(self).items() if isinstance(v, np.ndarray)}

    def truth_columns(self) -> dict[str, FloatArray]:
        """The truth series as flat named columns (what :meth:`to_csv` writes)."""
        axes = ("x", "y", "z", "roll", "pitch", "yaw")
        cols: dict[str, FloatArray] = {"t": self.t}
        for i, a in enumerate(axes):
            cols[f"vehicle_{a}"] = self.vehicle_pose[:, i]
        for prefix, arr in (
            ("q_true", self.q_true),
            ("q_measured", self.q_measured),
            ("q_setpoint", self.q_setpoint),
            ("q_master", self.q_master),
        ):
            for i, name in enumerate(self.joint_names):
                cols[f"{prefix}_{name}"] = arr[:, i]
        cols["jaw"] = self.jaw
        for i, a in enumerate(axes[:3]):
            cols[f"tool_{a}"] = self.tool_pos[:, i]
        for r in range(3):
            for c in range(3):
                cols[f"tool_R{r}{c}"] = self.tool_rot[:, r, c]
        cols["cmd_mode"] = self.cmd_mode.astype(np.float64)
        cols["holding"] = self.holding.astype(np.float64)
        return cols

    def to_csv(self, path: Path) -> None:
        """Write the truth series, one row per sample, a header of column names."""
        cols = self.truth_columns()
        names = list(cols)
        table = np.column_stack([cols[n] for n in names]) if len(self.t) else np.empty((0, 0))
        with Path(path).open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            for row in table:
                w.writerow([repr(float(x)) for x in row])


class SimTables:
    """The simulator's log as it grows: truth, nav fixes, DVL samples, commands.

    Each table's columns are laid out as :meth:`SimLog.from_tables` reads them.
    """

    def __init__(self) -> None:
        self.truth = _Rows(_width(_TRUTH))
        self.fixes = _Rows(_width(_FIX), 256)
        self.dvl = _Rows(_width(_DVL), 256)
        self.commands = _Rows(_width(_CMD), 4096)

    def sim_log(self, joint_names: tuple[str, ...]) -> SimLog:
        """Everything logged so far (copies: logging may go on)."""
        return SimLog.from_tables(
            joint_names,
            self.truth.array(),
            self.fixes.array(),
            self.dvl.array(),
            self.commands.array(),
        )
