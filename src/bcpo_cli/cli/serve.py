"""``bcpo serve``: a live, seed-averaged, read-only view of the store in the browser (bcpo_cli.serve)."""

from __future__ import annotations

import ipaddress
import secrets
import socket

import typer
from rich.text import Text

from ..store import redact
from .common import DBOption, bad_input, console, open_for_reading

SERVE_EXTRA = "pip install 'bcpo-cli[serve]'"


def is_loopback(host: str) -> bool:
    """Whether ``host`` binds this machine only (127.0.0.0/8, ::1, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def serve(
    db: str | None = DBOption,
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind. Anything but loopback needs "
                             "--token (or gets a generated one, printed with the URL)."),
    port: int = typer.Option(8050, "--port", help="TCP port (1-65535)."),
    token: str | None = typer.Option(
        None, "--token", help="A secret every request must carry (the printed URL carries it once; a "
        "cookie keeps it). Default: none on loopback, generated otherwise."),
) -> None:
    """Serve a live web view of the store: runs, their curves, and each task's seed-averaged experiment.

    Read-only (it never writes to the database), every script served by the app itself (no CDN), and
    updated within a second of a training process writing a row.  Stop it with Ctrl-C."""
    if not 1 <= port <= 65535:
        bad_input(f"invalid --port {port}; valid: 1-65535")
    if token is not None and len(token) < 8:
        bad_input("--token must be at least 8 characters (it is the only lock on the data)")
    try:  # the serve extra, each part by name (whatever of ours is imported already)
        import plotly  # noqa: F401
        import starlette  # noqa: F401
        import uvicorn
    except ImportError as e:
        bad_input(f"bcpo serve needs the serve extra ({e.name} is missing): {SERVE_EXTRA}")
    from ..serve.app import create_app
    store = open_for_reading(db)  # exit 2 on a missing, corrupt or foreign database, like the reports
    url = store.url
    store.close()
    loopback = is_loopback(host)
    if not loopback and token is None:
        token = secrets.token_urlsafe(24)
    try:  # a port in use or an address not of this machine: say so before anything starts
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host.strip("[]"), port))
    except OSError as e:
        bad_input(f"cannot listen on {host}:{port} ({e.strerror}); pass another --port or --host")
    if not loopback:
        console.print(Text.assemble(("Warning: ", "bold yellow"), f"serving on {host}, reachable from other "
                                    "machines: anyone with the token can read every run."), highlight=False)
    shown = "localhost" if loopback else (socket.gethostname() if host in ("0.0.0.0", "::") else host)
    link = f"http://{shown}:{port}/" + (f"?token={token}" if token else "")
    console.print(Text.assemble("Serving ", (redact(url), "bold"), " read-only at ", (link, "bold cyan"),
                                " (Ctrl-C stops)"), highlight=False, soft_wrap=True)
    app = create_app(url, token=token, loopback_only=loopback)
    uvicorn.run(app, host=host.strip("[]"), port=port, log_level="warning")
