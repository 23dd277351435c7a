"""The mutmut name patterns of the functions a change touched: every function or method of a
module in ``[tool.mutmut] only_mutate`` with a line added or changed since REV (the working
tree against REV, uncommitted edits included). One pattern per line; none if nothing changed.

    python mutation/changed.py REV
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HUNK = re.compile(r"^@@ -\d+(?:,\d+)? \+(\d+)(?:,(\d+))? @@")


def changed_lines(rev: str, path: str) -> set[int]:
    """Lines of ``path`` (new numbering) that the diff against ``rev`` adds or changes."""
    diff = subprocess.run(
        ["git", "diff", "-U0", rev, "--", path], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    lines: set[int] = set()
    for match in map(HUNK.match, diff.splitlines()):
        if match:
            start, count = int(match[1]), int(match[2] or 1)
            lines.update(range(start, start + count))
    return lines


def patterns(path: str, lines: set[int]) -> list[str]:
    """mutmut's names for the top-level functions and methods that overlap ``lines``."""
    module = path.removesuffix(".py").replace("/", ".")
    found = []
    for node in ast.parse((ROOT / path).read_text()).body:
        owners = [(node, None)] if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) else []
        if isinstance(node, ast.ClassDef):
            owners = [(f, node.name) for f in node.body if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef)]
        for func, cls in owners:
            first = min([func.lineno, *(d.lineno for d in func.decorator_list)])
            if lines & set(range(first, (func.end_lineno or func.lineno) + 1)):
                name = f"x\u01c1{cls}\u01c1{func.name}" if cls else f"x_{func.name}"
                found.append(f"{module}.{name}__mutmut_*")
    return found


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python mutation/changed.py REV", file=sys.stderr)
        return 2
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mutmut"]
    try:
        found = [name for path in config["only_mutate"] for name in patterns(path, changed_lines(argv[0], path))]
    except subprocess.CalledProcessError as exc:
        print(f"mutation/changed.py: git diff failed: {exc.stderr.strip()}", file=sys.stderr)
        return 2
    if found:
        print("\n".join(found))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
