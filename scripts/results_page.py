"""Keep an annotated results page in step with its database: every generated block of the page is the
output of the ``bcpo report`` command written in its opening marker, and only the text between blocks is
written by hand.

    <!-- bcpo report --table testing --format markdown --db results.db.example -->
    ...the command's output, written by this script...
    <!-- end -->

    <!-- bcpo report --figure stress --out docs/results/stress.png --db results.db.example -->
    ![stress](results/stress.png)
    <!-- end -->

``python scripts/results_page.py docs/results.md`` re-runs every block's command (from the repository
root, where the paths in the markers are relative) and rewrites the blocks; ``--check`` rewrites nothing
and exits 1 when a table block differs from what its command prints now (figures are images: ``--check``
only checks that the command still runs).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- (bcpo report [^\n]*?) -->\n)(.*?)(<!-- end -->)", re.S)


def run(command: str) -> str:
    """The output of one ``bcpo report`` command line, run in-process (exit status 0 required)."""
    from typer.testing import CliRunner

    from bcpo_cli.cli import app

    args = shlex.split(command)[1:]
    r = CliRunner().invoke(app, args, catch_exceptions=False)
    if r.exit_code != 0:
        raise SystemExit(f"`{command}` exited {r.exit_code}:\n{r.output}")
    return r.stdout


def block_body(command: str, page: Path, check: bool) -> str:
    """A block's new text: a table command's output, or a figure command's image link (drawn anew, or
    with ``check`` drawn into a scratch directory so the committed image stays)."""
    args = shlex.split(command)
    if "--figure" not in args:
        return run(command)
    i = args.index("--out") + 1
    target = ROOT / args[i]
    if check:
        with tempfile.TemporaryDirectory() as d:
            args[i] = str(Path(d) / target.name)
            run(shlex.join(args))
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        run(command)
    name = args[args.index("--figure") + 1]
    return f"![{name}]({os.path.relpath(target, page.parent)})\n"


def refresh(page: Path, check: bool = False) -> list[str]:
    """Rewrite (or, with ``check``, compare) every block of ``page``; returns the commands whose table
    output differs from the page."""
    text = page.read_text(encoding="utf-8")
    stale: list[str] = []

    def sub(m: re.Match[str]) -> str:
        body = block_body(m.group(2), page, check)
        if check and "--figure" not in m.group(2) and body != m.group(3):
            stale.append(m.group(2))
        return m.group(1) + body + m.group(4)

    new = BLOCK.sub(sub, text)
    if not check and new != text:
        page.write_text(new, encoding="utf-8")
    return stale


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("page", type=Path)
    ap.add_argument("--check", action="store_true", help="compare, write nothing; exit 1 if stale")
    a = ap.parse_args()
    os.chdir(ROOT)
    stale = refresh(a.page.resolve(), a.check)
    for c in stale:
        print(f"stale: {c}", file=sys.stderr)
    sys.exit(1 if stale else 0)


if __name__ == "__main__":
    main()
