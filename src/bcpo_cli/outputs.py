"""Writing the files the CLI produces (report figures, tables, index, the pruned database) safely.

Two rules, for every output:

* **Never through a link, never half-written.**  A file is written to a temporary name in its target
  directory and then renamed into place (``os.replace``).  The rename replaces a symlink itself rather
  than the file it points at, so a link named ``fig.png`` pointing at the result database can never turn
  the database into a PNG, and a reader never sees a partly written file (Ctrl-C, full disk: the
  temporary file is removed and the old output stays as it was).
* **Never over something that is not ours** unless the user says ``--force``.  What counts as ours is the
  caller's call (a ``Target``'s ``ours`` predicate): a figure file whose header shows the format we would
  write, a file that a previous ``bcpo report --all`` listed in its directory's manifest.  A symlink is
  never ours (its target may be anything, anywhere), nor is a directory or any other non-regular entry.

Checking comes first (``check``), for every target of a command, before anything is written, so a refusal
leaves every file as it was.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

MAGIC = {".png": b"\x89PNG\r\n\x1a\n", ".pdf": b"%PDF-", ".db": b"SQLite format 3\x00"}
"""File headers of the binary formats we write, by suffix."""


class OutputRefused(ValueError):
    """An output path is a link or an existing file that is not ours, and ``--force`` was not given."""


def has_format(path: Path, suffix: str | None = None) -> bool:
    """Whether the regular file ``path`` starts with the header of the format its suffix (or ``suffix``)
    names: a figure we wrote earlier, not a database or a document that happens to carry the name."""
    magic = MAGIC.get((suffix or path.suffix).lower())
    if magic is None or not path.is_file():
        return False
    with open(path, "rb") as f:
        return f.read(len(magic)) == magic


MARK = "bcpo-cli"
"""What a figure we write carries in its metadata (PNG ``Software``, PDF ``Creator``): ``written_by_us``
tells our figure from any other PNG or PDF of the same name (a thesis, a plot of the user's own)."""


def written_by_us(path: Path) -> bool:
    """Whether ``path`` is a figure bcpo wrote: its format's header (``has_format``) and our mark in its
    metadata.  A PNG's text chunks come before its image data; a PDF's Info dictionary is near its end."""
    if not has_format(path):
        return False
    data = path.read_bytes()
    if path.suffix.lower() == ".png":
        return b"tEXtSoftware\x00" + MARK.encode() in data.split(b"IDAT", 1)[0]
    return b"/Creator (" + MARK.encode() in data[-4096:]


PROBE_BYTES = 64 * 1024
"""Bytes the writability probe really writes (and syncs): an empty probe file was created on a full disk
too, so `report --all` passed its check and then stopped after 29 files with ENOSPC."""
FIGURE_BYTES = 4 * 2**20
"""Room one figure needs (the largest the example's report draws is 0.3 MB)."""
REPORT_BYTES = 16 * 2**20
"""Room `report --all` needs (1.8 MB for the example's 42 files; a larger database draws larger figures)."""


def free_bytes(directory: Path) -> int:
    st = os.statvfs(directory)
    return st.f_bavail * st.f_frsize


def check_writable(directory: Path, option: str = "--out", need: int = PROBE_BYTES) -> None:
    """Raise ``OutputRefused`` unless ``need`` bytes can be written in ``directory`` (or, if it does not
    exist yet, in its nearest existing ancestor): the filesystem must report that much free, and a probe
    of real bytes is written, synced and removed, so a read-only filesystem, a directory without write
    permission or a full disk is a one-line error before anything is written, not an OSError halfway."""
    d = directory
    while not d.exists() and d != d.parent:
        d = d.parent
    probe = d / f".bcpo-write-probe-{secrets.token_hex(4)}"
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        try:
            os.write(fd, bytes(min(need, PROBE_BYTES)))
            os.fsync(fd)
        finally:
            os.close(fd)
            probe.unlink(missing_ok=True)
        free = free_bytes(d)
    except OSError as e:
        raise OutputRefused(f"{option}: cannot write into {str(d)!r} ({e.strerror}); valid: a directory "
                            "you can write to, with free space") from None
    if free < need:
        raise OutputRefused(f"{option}: {str(d)!r} has {free / 1e6:.1f} MB free and this writes up to "
                            f"{need / 1e6:.1f} MB; valid: free some space or choose another directory")


def check(path: Path, *, force: bool, ours: Callable[[Path], bool] = lambda _: False,
          option: str = "--out", need: int = PROBE_BYTES) -> None:
    """Raise ``OutputRefused`` unless ``path`` may be (re)written: it does not exist, or it is a regular
    file (not a link) that ``ours`` accepts, or ``force`` is given and it is not a directory; and its
    directory can take ``need`` bytes (``check_writable``)."""
    _check_entry(path, force=force, ours=ours, option=option)
    check_writable(path.parent, option, need)


def _check_entry(path: Path, *, force: bool, ours: Callable[[Path], bool], option: str) -> None:
    if path.is_symlink():
        if not force:
            raise OutputRefused(f"{option} {str(path)!r} is a symbolic link; bcpo never writes through links "
                                "(pass --force to replace the link itself with the new file)")
        return
    if not path.exists():
        return
    if path.is_dir():
        raise OutputRefused(f"{option} {str(path)!r} is a directory; valid: a file path")
    if force or (path.is_file() and ours(path)):
        return
    raise OutputRefused(f"{option} {str(path)!r} already exists and is not an output bcpo may replace "
                        "(pass --force to replace it)")


def check_dir(path: Path, *, force: bool, option: str = "--out", need: int = PROBE_BYTES) -> None:
    """Raise ``OutputRefused`` unless ``path`` is (or can be created as) a directory we may write into:
    a symlink to a directory is refused without ``force`` (files would land wherever it points)."""
    if path.is_symlink() and not force:
        raise OutputRefused(f"{option} {str(path)!r} is a symbolic link; bcpo never writes through links "
                            "(pass --force to write into the directory it points at)")
    if path.exists() and not path.is_dir():
        raise OutputRefused(f"{option} {str(path)!r} exists and is not a directory; valid: a directory path")
    check_writable(path, option, need)


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix, so writers that go by it pick the format);
    once the block has written it, rename it onto ``path``.  On any error (Ctrl-C included) the temporary
    file is removed and ``path`` is left as it was."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: Path, data: bytes) -> None:
    with replacing(path) as tmp:
        with open(tmp, "xb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_text(path: Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))
