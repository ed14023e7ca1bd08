"""Module and function sizes of the package: no module over ~500 lines, no function over ~80.

Prints every module over ``--module-lines`` and every function (or method) over
``--function-lines``, with its line count; exit 1 if any is found that
``ALLOWED`` does not list with a reason. ``tests/test_sizes.py`` runs the same
check (:func:`unexplained`) and also fails on an ``ALLOWED`` entry that no
longer applies, so the table only ever holds live exceptions.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "orion_daemon"
MODULE_LINES = 500
FUNCTION_LINES = 80

#: path relative to the package (or "path:function") -> why it may be longer.
ALLOWED: dict[str, str] = {
    "motion/controller.py": (
        "one class for compensated mode's three tasks (predictor, compensation + IK, output), "
        "which share state by latest-value handoff; their math already lives in its own "
        "modules, and splitting the class would scatter that shared state"
    ),
    "motion/kinematics.py": (
        "one solver: the damped iteration and its two step schemes (prioritised with "
        "pinned limits; priced in the rate-bound box) share the merit, the limits of the "
        "solve and its per-solve state; the dense math and the closed form already live "
        "in linalg.py and wrist.py"
    ),
}


def oversized(
    module_lines: int = MODULE_LINES,
    function_lines: int = FUNCTION_LINES,
    package: Path = PACKAGE,
) -> list[tuple[str, int]]:
    """Every module and function of ``package`` over its limit, as (name, lines)."""
    out: list[tuple[str, int]] = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package).as_posix()
        text = path.read_text()
        n = len(text.splitlines())
        if n > module_lines:
            out.append((rel, n))
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > function_lines:
                    out.append((f"{rel}:{node.name}", length))
    return out


def unexplained(found: list[tuple[str, int]]) -> list[tuple[str, int]]:
    """The oversized names that ``ALLOWED`` gives no reason for."""
    return [(name, n) for name, n in found if not ALLOWED.get(name)]


def stale(found: list[tuple[str, int]]) -> list[str]:
    """``ALLOWED`` entries that are no longer oversized (or no longer exist)."""
    names = {name for name, _ in found}
    return sorted(name for name in ALLOWED if name not in names)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--module-lines", type=int, default=MODULE_LINES)
    ap.add_argument("--function-lines", type=int, default=FUNCTION_LINES)
    args = ap.parse_args()
    bad = 0
    for name, n in oversized(args.module_lines, args.function_lines):
        reason = ALLOWED.get(name)
        print(f"{name}: {n} lines" + (f" (allowed: {reason})" if reason else ""))
        bad += not reason
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
