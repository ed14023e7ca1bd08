"""Compare the frames a replay produced with the recorded ones, exactly or within N LSB."""

from collections.abc import Sequence
from dataclasses import dataclass

from orion_daemon.can.codec import Codec
from orion_daemon.replay.log import (
    US,
    LogFrame,
)


# ====================================================================== compare
@dataclass(frozen=True, slots=True)
class Mismatch:
    frame: str  # DBC message name
    index: int  # n-th frame of that ID (0-based)
    t_s: float  # since the origin (recorded frame, or produced if none was recorded)
    detail: str

    def line(self) -> str:
        return f"{self.frame} #{self.index} at {self.t_s:.6f} s: {self.detail}"


@dataclass(frozen=True)
class Comparison:
    compared: dict[str, int]  # frame name -> pairs compared
    mismatches: tuple[Mismatch, ...]  # every mismatching pair or unpaired frame, by time
    criterion: str
    max_lsb: dict[str, int]  # frame name -> largest signal difference seen (raw steps)
    max_dt_us: int

    @property
    def ok(self) -> bool:
        return not self.mismatches

    @property
    def first(self) -> Mismatch | None:
        return self.mismatches[0] if self.mismatches else None

    def summary_lines(self) -> list[str]:
        total = sum(self.compared.values())
        per = ", ".join(f"{n} {c}" for n, c in self.compared.items())
        lines = [
            f"compare ({self.criterion}): {total} frame pairs ({per}), "
            f"{len(self.mismatches)} mismatch(es), largest time difference "
            f"{self.max_dt_us} µs, largest signal difference "
            + (", ".join(f"{n} {v} LSB" for n, v in self.max_lsb.items()) or "0 LSB")
        ]
        if self.first is not None:
            lines.insert(0, f"first mismatch: {self.first.line()}")
        return lines


def _raw_signals(codec: Codec, frame_id: int, data: bytes) -> dict[str, int] | None:
    spec = codec.by_id.get(frame_id)
    if spec is None or len(data) != spec.length:
        return None
    try:
        raw = spec.message.decode(bytes(data), decode_choices=False, scaling=False)
    except Exception:  # cantools' decode errors are not one type
        return None
    return {k: int(v) for k, v in raw.items()}


def _signal_step(codec: Codec, frame_id: int, name: str) -> float:
    return float(codec.by_id[frame_id].message.get_signal_by_name(name).scale)


def compare(
    recorded: Sequence[LogFrame],
    produced: Sequence[LogFrame],
    codec: Codec,
    origin_us: int,
    *,
    tolerance_lsb: int | None = None,
    time_tolerance_s: float = 0.0,
) -> Comparison:
    """Pair the frames of each ID in order and check each pair.

    ``tolerance_lsb=None``: payloads must be byte-identical (counter and CRC
    included). An integer N: every decoded signal but Counter and CRC must lie
    within N raw steps (joints: 0.0002 rad; jaw: 0.05 mm), Mode exactly.
    Times must agree within ``time_tolerance_s`` (µs resolution). Produced
    frames later than the last recorded output frame (plus the time tolerance)
    are not compared: the recording had ended.
    """
    tol_us = round(time_tolerance_s * US)
    end_us = max((f.us for f in recorded), default=origin_us) + tol_us
    by_id_r: dict[int, list[LogFrame]] = {}
    by_id_p: dict[int, list[LogFrame]] = {}
    for f in recorded:
        by_id_r.setdefault(f.frame.frame_id, []).append(f)
    for f in produced:
        if f.us <= end_us:
            by_id_p.setdefault(f.frame.frame_id, []).append(f)
    mismatches: list[tuple[int, Mismatch]] = []
    compared: dict[str, int] = {}
    max_lsb: dict[str, int] = {}
    max_dt = 0

    def name_of(fid: int) -> str:
        spec = codec.by_id.get(fid)
        return spec.name if spec is not None else f"{fid:#05x}"

    def rel(us: int) -> float:
        return (us - origin_us) / US

    for fid in sorted(set(by_id_r) | set(by_id_p)):
        name = name_of(fid)
        rs, ps = by_id_r.get(fid, []), by_id_p.get(fid, [])
        n = min(len(rs), len(ps))
        compared[name] = n
        for i in range(n):
            r, p = rs[i], ps[i]
            dt = p.us - r.us
            max_dt = max(max_dt, abs(dt))
            detail = _pair_difference(codec, fid, r.frame.data, p.frame.data, tolerance_lsb)
            if detail is not None:
                diff, lsb = detail
                max_lsb[name] = max(max_lsb.get(name, 0), lsb)
                if diff:
                    mismatches.append((r.us, Mismatch(name, i, rel(r.us), diff)))
                    continue
            if abs(dt) > tol_us:
                mismatches.append(
                    (
                        r.us,
                        Mismatch(
                            name,
                            i,
                            rel(r.us),
                            f"produced at {rel(p.us):.6f} s, {dt:+d} µs from the recording",
                        ),
                    )
                )
        for r in rs[n:]:
            mismatches.append(
                (r.us, Mismatch(name, len(ps), rel(r.us), "recorded, but the replay sent none"))
            )
        for i, p in enumerate(ps[n:], n):
            mismatches.append(
                (p.us, Mismatch(name, i, rel(p.us), "sent by the replay, not in the recording"))
            )
    mismatches.sort(key=lambda m: m[0])
    criterion = (
        "exact payload" if tolerance_lsb is None else f"signals within {tolerance_lsb} LSB"
    ) + f", times within {tol_us} µs"
    return Comparison(compared, tuple(m for _, m in mismatches), criterion, max_lsb, max_dt)


def _pair_difference(
    codec: Codec, fid: int, rec: bytes, prod: bytes, tolerance_lsb: int | None
) -> tuple[str, int] | None:
    """``(what differs or "", largest signal step difference)``; None: not decodable."""
    raw_r = _raw_signals(codec, fid, rec)
    raw_p = _raw_signals(codec, fid, prod)
    lsb = 0
    worst = ""
    worst_sig = ""
    if raw_r is not None and raw_p is not None:
        for sig, a in raw_r.items():
            if sig in ("Counter", "CRC", "Mode"):
                continue
            d = abs(raw_p.get(sig, a) - a)
            if d > lsb:
                lsb = d
                step = _signal_step(codec, fid, sig)
                worst, worst_sig = f"{sig} differs by {d} LSB ({d * step:.6g})", sig
    if tolerance_lsb is None:
        if rec == prod:
            return "", lsb
        what = "payload differs"
        if raw_r is not None and raw_p is not None:
            changed = [s for s in raw_r if raw_r[s] != raw_p.get(s)]
            if changed == [worst_sig]:
                what = worst
            else:
                what = ", ".join(changed) + " differ" + (f"; {worst}" if worst else "")
        return f"recorded {rec.hex().upper()} produced {prod.hex().upper()}: {what}", lsb
    if raw_r is None or raw_p is None:
        if rec == prod:
            return "", 0
        return f"recorded {rec.hex().upper()} produced {prod.hex().upper()}: undecodable", 0
    if raw_r.get("Mode") != raw_p.get("Mode"):
        return f"Mode {raw_r.get('Mode')} recorded, {raw_p.get('Mode')} produced", lsb
    if lsb > tolerance_lsb:
        return f"{worst} > {tolerance_lsb} LSB", lsb
    return "", lsb
