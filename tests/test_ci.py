"""``.ci/run`` runs the README's test command exactly as a new user types it (issue 22: CI installed more
extras and ran in a wide terminal, so a fresh clone failed where CI passed)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CI = (ROOT / ".ci" / "run").read_text()


def readme_commands() -> list[str]:
    """The one-line commands of the README's bash blocks."""
    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    return [line for b in blocks for line in b.splitlines() if line.startswith("python3 -m venv")]


def test_ci_runs_the_readme_test_command_verbatim():
    cmds = [c for c in readme_commands() if "pytest" in c]
    assert len(cmds) == 1, cmds
    assert cmds[0] in CI.splitlines(), f".ci/run must contain the README's test command as a line: {cmds[0]}"


def test_ci_runs_like_a_pipe_with_the_postgres_server_and_a_fresh_clone():
    lines = CI.splitlines()
    assert any(re.fullmatch(r"unset (\w+ )*COLUMNS( \w+)*", ln) for ln in lines)
    assert "pg_start" in lines and "postgres.sh" in CI and "git clone" in CI


def test_every_test_that_needs_the_ray_extra_runs_in_ci():
    """The README's [test] install has no Ray: those tests skip there, so .ci/run runs them afterwards."""
    needs_ray = [p.name for p in sorted((ROOT / "tests").glob("test_*.py"))
                 if p.name != Path(__file__).name and re.search(r'importorskip\("ray"\)|needs=\("ray"',
                                                                p.read_text())]
    start = CI.index("python -m pytest tests/")
    ray_line = CI[start:CI.index("status=$?", start)]  # the second pytest, with its continuation lines
    assert needs_ray and all(f"tests/{n}" in ray_line for n in needs_ray), (needs_ray, ray_line)


def _slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_every_relative_link_of_the_user_docs_resolves():
    """The README's links into docs/ (and the docs' among themselves), anchors included: the README's
    first screen points to docs/usage.md and docs/operations.md for what moved there."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    checked = 0
    for page in pages:
        text = page.read_text(encoding="utf-8")
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            assert dest.exists(), f"{page.name}: {target}"
            if anchor and dest.suffix == ".md":
                heads = re.findall(r"^#+ (.+)$", dest.read_text(encoding="utf-8"), re.M)
                assert anchor in {_slug(h) for h in heads}, f"{page.name}: {target}"
            checked += 1
    assert checked >= 15
