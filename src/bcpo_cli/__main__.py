"""``python -m bcpo_cli``: the ``bcpo`` command.

``python -m`` puts the working directory first on ``sys.path``, so a file there named like any module
bcpo imports later (lazily: ``ray``, ``pandas`` in a report, a task's gymnasium env) would run in its
place.  The package never imports from the working directory: it is taken off the path first, as
``python -P`` (PYTHONSAFEPATH) does."""

import os
import sys

_cwd = os.path.realpath(os.getcwd())
sys.path[:] = [p for p in sys.path if p not in ("", ".") and os.path.realpath(p or ".") != _cwd]

from bcpo_cli.cli import main  # noqa: E402

main()
