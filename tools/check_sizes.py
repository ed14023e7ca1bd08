"""Module and function sizes of the package: no module over ~500 lines, no function over ~80.

Prints every module over ``--module-lines`` and every function (or method) over
``--function-lines``, with its line count; exit 1 if any is found that
``ALLOWED`` does not list with a reason. Run by tests/test_layout.py.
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
ALLOWED: dict[str, str] = {}


def oversized(module_lines: int, function_lines: int) -> list[tuple[str, int]]:
    out: list[tuple[str, int]] = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(PACKAGE))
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--module-lines", type=int, default=MODULE_LINES)
    ap.add_argument("--function-lines", type=int, default=FUNCTION_LINES)
    args = ap.parse_args()
    bad = 0
    for name, n in oversized(args.module_lines, args.function_lines):
        reason = ALLOWED.get(name)
        print(f"{name}: {n} lines" + (f" (allowed: {reason})" if reason else ""))
        bad += reason is None
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
