"""The per-module summary of a mutmut run (``scripts/mutation.sh``): killed, survived, timeout, crashed, no
tests, equivalent (listed in docs/testing.md) and the score, (killed + timeout + crashed) / (killed +
survived + timeout + crashed + no tests): a mutant that makes the tests run past mutmut's time limit (an
endless loop) or kills their process (a segfault, say in MuJoCo's C code) is caught too, one that no test
reaches is missed as a survivor is, and the equivalent ones are left out.  Also: how many
mutants each module has (generated), how many are not checked yet, and the wall time its runs took.
Read from ``mutmut results --all true``.

    python scripts/mutation_summary.py [MODULE ...]     # e.g. buffer sac algos
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EQUIVALENT = re.compile(r"^\| `(bcpo_cli\.[\w.]+__mutmut_\d+)` \|", re.M)
"""A row of docs/testing.md's equivalent-mutant table: | `bcpo_cli.mod.x_f__mutmut_3` | reason |."""


def equivalent() -> set[str]:
    doc = ROOT / "docs" / "testing.md"
    return set(EQUIVALENT.findall(doc.read_text(encoding="utf-8"))) if doc.exists() else set()


def results() -> list[tuple[str, str]]:
    out = subprocess.run(["mutmut", "results", "--all", "true"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    rows = []
    for line in out.splitlines():
        name, _, status = line.strip().partition(": ")
        if name.startswith("bcpo_cli.") and status:
            rows.append((name, status.strip()))
    return rows


def stale(rows: list[tuple[str, str]], eq: set[str]) -> list[str]:
    """Mutants listed in docs/testing.md as equivalent that a test now kills: the listing is out of date
    (a killed mutant computes something else, so its reason is wrong)."""
    return sorted(name for name, status in rows if name in eq and status == "killed")


def module_of(name: str, modules: list[str]) -> str | None:
    mod = name.split(".x")[0] if ".x" in name else name.rsplit(".", 1)[0]
    for m in sorted(modules, key=len, reverse=True):
        if mod == f"bcpo_cli.{m}" or mod.startswith(f"bcpo_cli.{m}."):
            return m
    return None


def times() -> Counter:
    """Wall seconds each module's ``mutmut run`` took, summed over sittings (``mutants/times.txt``, one
    ``MODULE SECONDS`` line per run that ``scripts/mutation.sh`` wrote)."""
    out: Counter = Counter()
    path = ROOT / "mutants" / "times.txt"
    for line in path.read_text().splitlines() if path.exists() else []:
        m, _, sec = line.partition(" ")
        if sec.strip().isdigit():
            out[m] += int(sec)
    return out


def main(modules: list[str]) -> int:
    eq = equivalent()
    counts: dict[str, Counter] = defaultdict(Counter)
    rows: list[tuple[str, str]] = []  # the selected modules' mutants
    for name, status in results():
        m = module_of(name, modules)
        if m is not None:
            rows.append((name, status))
            status = "crashed" if status == "segfault" else status  # the tests' process died: caught
            counts[m]["equivalent" if name in eq and status == "survived" else status] += 1
            counts[m]["generated"] += 1
    spent = times()
    cols = ["generated", "killed", "survived", "timeout", "crashed", "no tests", "equivalent", "not checked"]
    print(f"{'module':<20}" + "".join(f"{c:>12}" for c in cols) + f"{'score':>8}{'time':>9}")
    total: Counter = Counter()
    for m in modules:
        c = counts[m]
        total.update(c)
        print(_row(m, c, cols, spent[m]))
    print(_row("all", total, cols, sum(spent[m] for m in modules)))
    for name in stale(rows, eq):
        print(f"listed as equivalent but killed (take it out of docs/testing.md): {name}")
    return 0


def _row(name: str, c: Counter, cols: list[str], seconds: int) -> str:
    caught = c["killed"] + c["timeout"] + c["crashed"]
    judged = caught + c["survived"] + c["no tests"]
    score = f"{100 * caught / judged:.1f}%" if judged else "-"
    spent = f"{seconds / 3600:.1f} h" if seconds >= 360 else f"{seconds / 60:.0f} min" if seconds else "-"
    return f"{name:<20}" + "".join(f"{c[k]:>12}" for k in cols) + f"{score:>8}{spent:>9}"


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] or ["sac", "fastsac", "ib", "fastib", "encoders", "buffer", "training",
                                   "algos", "envs.mujoco_mass"]))
