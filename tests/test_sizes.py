"""The package's size rule (issue 9): no module over ~500 lines, no function over ~80,
unless ``tools/check_sizes.py`` states why in its ``ALLOWED`` table."""

from __future__ import annotations

from pathlib import Path

from tools.check_sizes import (
    ALLOWED,
    FUNCTION_LINES,
    MODULE_LINES,
    oversized,
    stale,
    unexplained,
)


def test_every_oversized_module_and_function_has_a_stated_reason() -> None:
    bad = unexplained(oversized())
    listing = "\n".join(f"  {name}: {n} lines" for name, n in bad)
    assert not bad, (
        f"over {MODULE_LINES} lines (module) or {FUNCTION_LINES} (function), with no reason "
        f"in tools/check_sizes.py ALLOWED:\n{listing}"
    )


def test_every_allowed_entry_still_applies() -> None:
    gone = stale(oversized())
    assert not gone, f"ALLOWED entries no longer oversized, remove them: {gone}"


def test_the_check_finds_what_it_is_meant_to(tmp_path: Path) -> None:
    """A module and a function just over the limits are found; ones at the limits are not."""
    body = "\n".join(f"    x{i} = {i}" for i in range(FUNCTION_LINES - 1))
    (tmp_path / "long.py").write_text(f"def f():\n{body}\n\n\ndef g():\n{body}\n    x = 0\n")
    (tmp_path / "big.py").write_text("x = 0\n" * (MODULE_LINES + 1))
    (tmp_path / "ok.py").write_text("x = 0\n" * MODULE_LINES)
    found = dict(oversized(package=tmp_path))
    assert found == {"big.py": MODULE_LINES + 1, "long.py:g": FUNCTION_LINES + 1}
    assert all(reason.strip() for reason in ALLOWED.values())
