"""docs/can-frames.md's frame table agrees with the DBC: IDs, names, periods, counter bits."""

from __future__ import annotations

import re
from pathlib import Path

import cantools
import cantools.database

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "can-frames.md"
DBC = REPO / "hwconfig" / "orion7p.dbc"

ROW = re.compile(r"^\| (0x[0-9a-fA-F]+) \| (\w+) \| [^|]+ \| (\d+) ms \| (\d+)–(\d+) \| [^|]+ \|$")


def table() -> dict[str, tuple[int, int, int, int]]:
    rows = {}
    for line in DOC.read_text().splitlines():
        if m := ROW.match(line):
            rows[m[2]] = (int(m[1], 16), int(m[3]), int(m[4]), int(m[5]))
    return rows


def test_every_dbc_frame_is_in_the_table_with_its_id_period_and_counter_bits() -> None:
    db = cantools.database.load_file(str(DBC), strict=True)
    assert isinstance(db, cantools.database.can.Database)
    rows = table()
    assert sorted(rows) == sorted(m.name for m in db.messages)
    for msg in db.messages:
        frame_id, period_ms, first, last = rows[msg.name]
        counter = msg.get_signal_by_name("Counter")
        assert frame_id == msg.frame_id, msg.name
        assert period_ms == msg.cycle_time, msg.name
        assert (first, last) == (counter.start, counter.start + counter.length - 1), msg.name
        assert counter.byte_order == "little_endian"


def test_the_status_bits_table_names_every_status_flag() -> None:
    from orion_daemon.core.modes import Status

    text = DOC.read_text()
    documented = dict(re.findall(r"^\| (\d+) \| ([A-Z_]+) \|", text, re.M))
    assert documented == {str(f.value.bit_length() - 1): f.name for f in Status if f.name}
