"""Every file the CLI writes goes through ``bcpo_cli.outputs``: renamed into place, never through a link,
never over a file that is not ours without ``--force`` (report figures, ``report --all``, ``runs prune``)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bcpo_cli import outputs
from bcpo_cli.cli import app
from bcpo_cli.reports import bundle
from reportdb import build

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("quick_bootstrap")


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture()
def db(tmp_path, monkeypatch) -> Path:
    """A report store with every figure's data, in the working directory."""
    monkeypatch.chdir(tmp_path)
    build(f"sqlite:///{tmp_path / 'r.db'}").close()
    return tmp_path / "r.db"


def _invoke(*args: str):
    r = runner.invoke(app, list(args), catch_exceptions=False)
    r.text = " ".join(r.output.split())
    return r


# -- the helper ------------------------------------------------------------------------------------------
def test_replacing_renames_into_place_and_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), outputs.replacing(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    outputs.write_text(target, "new")
    assert target.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_replacing_a_link_replaces_the_link_not_its_target(tmp_path):
    victim = tmp_path / "victim.db"
    victim.write_bytes(b"precious")
    link = tmp_path / "out.png"
    link.symlink_to(victim)
    outputs.write_bytes(link, b"\x89PNG\r\n\x1a\n...")
    assert victim.read_bytes() == b"precious" and not link.is_symlink()


@pytest.mark.parametrize("kind", ["link", "dangling", "foreign", "dir"])
def test_check_refuses_links_and_files_not_ours(tmp_path, kind):
    p = tmp_path / "x.png"
    if kind == "link":
        (tmp_path / "t").write_text("t")
        p.symlink_to(tmp_path / "t")
    elif kind == "dangling":
        p.symlink_to(tmp_path / "nowhere" / "t")
    elif kind == "foreign":
        p.write_text("mine")
    else:
        p.mkdir()
    with pytest.raises(outputs.OutputRefused, match="--force" if kind != "dir" else "directory"):
        outputs.check(p, force=False, ours=outputs.has_format)
    if kind != "dir":
        outputs.check(p, force=True)


def test_a_linked_output_directory_needs_force(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "rep").symlink_to("real")
    with pytest.raises(outputs.OutputRefused, match="--force"):
        outputs.check_dir(tmp_path / "rep", force=False)
    outputs.check_dir(tmp_path / "rep", force=True)


def test_a_file_of_the_format_we_write_is_ours(tmp_path):
    png, pdf = tmp_path / "a.png", tmp_path / "a.pdf"
    png.write_bytes(b"\x89PNG\r\n\x1a\nrest")
    pdf.write_bytes(b"SQLite format 3\x00")  # a database named .pdf is not a figure
    outputs.check(png, force=False, ours=outputs.has_format)
    with pytest.raises(outputs.OutputRefused):
        outputs.check(pdf, force=False, ours=outputs.has_format)


@pytest.mark.parametrize("suffix", [".png", ".pdf"])
def test_a_figure_of_the_users_own_is_not_ours(db, suffix):
    """A PNG or PDF another program wrote (a thesis, the user's own plot) is refused without --force,
    whatever its extension: only a figure carrying bcpo's mark (outputs.MARK) is ours."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    fig.savefig(f"thesis{suffix}")
    plt.close(fig)
    before = _sha(Path(f"thesis{suffix}"))
    assert outputs.has_format(Path(f"thesis{suffix}")) and not outputs.written_by_us(Path(f"thesis{suffix}"))
    r = _invoke("report", "--figure", "stress", "--out", f"thesis{suffix}", "--db", str(db))
    assert r.exit_code == 2 and "--force" in r.text and _sha(Path(f"thesis{suffix}")) == before
    r = _invoke("report", "--figure", "eval-curves", "--out", f"ours{suffix}", "--db", str(db))
    assert r.exit_code == 0 and outputs.written_by_us(Path(f"ours{suffix}")), r.output
    r = _invoke("report", "--figure", "eval-curves", "--out", f"ours{suffix}", "--db", str(db))
    assert r.exit_code == 0, r.output  # our own earlier figure: replaced without --force


# -- through the CLI -------------------------------------------------------------------------------------
def test_figure_onto_a_link_to_the_database_leaves_the_database_alone(db):
    before = _sha(db)
    Path("fig.png").symlink_to(db.name)
    r = _invoke("report", "--figure", "eval-curves", "--out", "fig.png", "--db", str(db))
    assert r.exit_code == 2 and "symbolic link" in r.text and "--force" in r.text
    assert _sha(db) == before and Path("fig.png").is_symlink()
    r = _invoke("report", "--figure", "eval-curves", "--out", "fig.png", "--db", str(db), "--force")
    assert r.exit_code == 0, r.output
    assert _sha(db) == before and not Path("fig.png").is_symlink() and outputs.has_format(Path("fig.png"))
    # an earlier figure is ours: drawing it again needs no --force
    r = _invoke("report", "--figure", "eval-curves", "--out", "fig.png", "--db", str(db))
    assert r.exit_code == 0, r.output
    assert not [p for p in Path().iterdir() if p.name.startswith(".")]  # no temporary file left


def test_report_all_twice_replaces_its_own_files_and_never_writes_outside(db):
    outside = Path("outside.html")
    outside.write_text("keep")
    Path("rep").mkdir()
    Path("rep/index.html").symlink_to("../outside.html")
    Path("rep/notes.txt").write_text("mine")  # a file bcpo would not write: left alone
    r = _invoke("report", "--all", "--out", "rep", "--db", str(db))
    assert r.exit_code == 2 and "index.html" in r.text and "--force" in r.text
    assert outside.read_text() == "keep" and sorted(os.listdir("rep")) == ["index.html", "notes.txt"]
    Path("rep/index.html").unlink()
    r = _invoke("report", "--all", "--out", "rep", "--db", str(db))
    assert r.exit_code == 0, r.output
    listed = bundle.manifest(Path("rep"))
    assert "index.html" in listed and "claims.csv" in listed and "notes.txt" not in listed
    r = _invoke("report", "--all", "--out", "rep", "--db", str(db))  # ours now: replaced, no --force
    assert r.exit_code == 0, r.output
    assert Path("rep/notes.txt").read_text() == "mine" and outside.read_text() == "keep"
    Path("rep/claims.csv").unlink()
    Path("rep/claims.csv").symlink_to("../outside.html")  # a link is never ours, even in our directory
    r = _invoke("report", "--all", "--out", "rep", "--db", str(db))
    assert r.exit_code == 2 and "claims.csv" in r.text and outside.read_text() == "keep"


def test_prune_never_follows_a_dangling_link_and_force_replaces_only_the_link(db):
    Path("o.db").symlink_to("made-by-prune.db")
    r = _invoke("runs", "prune", "--db", str(db), "--out", "o.db")
    assert r.exit_code == 2 and "--force" in r.text and not Path("made-by-prune.db").exists()
    r = _invoke("runs", "prune", "--db", str(db), "--out", "o.db", "--force")
    assert r.exit_code == 0, r.output
    assert not Path("made-by-prune.db").exists() and not Path("o.db").is_symlink()
    assert outputs.has_format(Path("o.db"), ".db")
    assert sorted(p.name for p in Path().iterdir() if p.name.startswith(".")) == []


@pytest.fixture()
def readonly_dir(tmp_path):
    """A read-only tmpfs mount (root ignores permission bits, not a read-only filesystem); skipped where
    this process may not mount."""
    import subprocess

    d = tmp_path / "ro"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a read-only tmpfs here: {r.stderr.decode().strip()}")
    yield d
    subprocess.run(["umount", str(d)], check=False)


def test_out_on_a_read_only_filesystem_is_a_one_line_error(db, readonly_dir):
    """report --figure, report --all and runs prune into a read-only filesystem: exit 2, one line naming
    the directory and the reason, nothing written (an OSError traceback before)."""
    before = _sha(db)
    for args in (["report", "--figure", "eval-curves", "--out", str(readonly_dir / "f.png")],
                 ["report", "--all", "--out", str(readonly_dir / "rep")],
                 ["runs", "prune", "--out", str(readonly_dir / "small.db")]):
        r = _invoke(*args, "--db", f"sqlite:///{db}")
        assert r.exit_code == 2, (args, r.output)
        assert "cannot write into" in r.text and "Read-only file system" in r.text, r.text
        assert "Traceback" not in r.output
    assert _sha(db) == before and not any(readonly_dir.iterdir())


def test_check_writable_probes_without_leaving_a_file(tmp_path):
    outputs.check_writable(tmp_path / "new" / "deeper")  # nearest existing ancestor: tmp_path
    assert list(tmp_path.iterdir()) == []
