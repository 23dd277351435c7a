"""The mutation score per module from mutmut's results: killed over the mutants run (the
equivalent ones are marked ``# pragma: no mutate`` with their reason, so mutmut makes none;
a mutant whose function no fast test calls counts as not killed), and every mutant not
killed, by name (``mutmut show NAME`` prints its diff).

    python mutation/score.py [PATTERN...]   only the mutants matching a pattern
"""

from __future__ import annotations

import fnmatch
import subprocess
import sys
import tomllib
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: An equivalent mutant's line, and the comment above it that gives the reason.
PRAGMA, REASON = "# pragma: no mutate", "# equivalent mutant"
#: mutmut's verdicts that a test caught the mutant.
CAUGHT = ("killed", "timeout", "caught by type check")
#: mutmut's verdict for a mutant it has not run yet (a run stopped early): not in the score.
NOT_RUN = "not checked"


def results() -> list[tuple[str, str]]:
    """(mutant name, verdict) of every mutant mutmut has made (``NOT_RUN``: not run yet)."""
    out = subprocess.run(["mutmut", "results", "--all", "true"], capture_output=True, text=True, check=True).stdout
    rows = [line.strip().rpartition(": ") for line in out.splitlines() if ": " in line]
    return [(name, verdict) for name, _, verdict in rows]


def equivalents() -> list[str]:
    """Every line of the mutated modules marked ``# pragma: no mutate``, with the reason the
    comment above it gives (``# equivalent mutant...``), as ``path:line: reason``."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mutmut"]
    out = []
    for path in config["only_mutate"]:
        lines = (ROOT / path).read_text().splitlines()
        for number, line in enumerate(lines, start=1):
            if PRAGMA in line:
                above = [x.strip() for x in lines[max(number - 4, 0) : number - 1]]
                start = next((k for k, x in enumerate(above) if x.startswith(REASON)), None)
                reason = " ".join(x.lstrip("# ") for x in above[start:]) if start is not None else "NO REASON GIVEN"
                out.append(f"{path}:{number}: {reason}")
    return out


def module_of(name: str) -> str:
    return name.split(".x_")[0].split(".x\u01c1")[0]


def main(patterns: list[str]) -> int:
    try:
        made = results()
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"mutation/score.py: cannot read mutmut's results: {exc}", file=sys.stderr)
        return 2
    rows = [(n, v) for n, v in made if not patterns or any(fnmatch.fnmatch(n, p) for p in patterns)]
    verdicts: dict[str, Counter[str]] = defaultdict(Counter)
    survivors = []
    for name, verdict in rows:
        verdicts[module_of(name)][verdict] += 1
        if verdict not in (*CAUGHT, NOT_RUN):
            survivors.append(f"{name}: {verdict}")
    print("| module | mutants | run | killed | not killed | score |")
    print("| --- | --- | --- | --- | --- | --- |")
    for module, counts in sorted(verdicts.items()):
        run = sum(counts.values()) - counts[NOT_RUN]
        caught = sum(counts[v] for v in CAUGHT)
        score = f"{100.0 * caught / run:.1f} %" if run else "-"
        print(f"| {module} | {sum(counts.values())} | {run} | {caught} | {run - caught} | {score} |")
    print("\n".join(["", "not killed:", *survivors]) if survivors else "\nno mutant that ran survived")
    print("\n".join(["", "equivalent, so not made (# pragma: no mutate):", *equivalents()]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
