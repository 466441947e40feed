"""The ``bcpo serve`` web app: a read-only view of the result store (Starlette; uvicorn serves it).

Pages are one static shell (``static/index.html``) that ``static/app.js`` fills from the JSON API below;
Plotly draws the curves, from the copy inside the ``plotly`` package, so every script and style comes
from this app (an offline cluster node has no CDN, and the Content-Security-Policy refuses any other
origin).  Pages poll ``/api/version`` once a second and refetch only what changed: a metric row a
training process writes shows within about a second.

Safety: the store is opened read-only (``ResultStore(read_only=True)``: SQLite ``mode=ro``, PostgreSQL
``default_transaction_read_only``); only GET is routed; the database URL is shown and errors are sent
with their password masked (``store.redact`` / ``store.scrub``); with a ``token`` every request must
carry it (``?token=`` once, then a cookie); without one only loopback Host headers are answered, so a web
page elsewhere cannot read the store through DNS rebinding.  A database that is being written, that
disappears or that cannot be read gives an error on the page (HTTP 503), never a crash.
"""

from __future__ import annotations

import secrets
import tempfile
import threading
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from sqlalchemy.exc import SQLAlchemyError
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send

from ..config import PRECISIONS
from ..reports import figures as F
from ..reports.data import NoData, Selection
from ..store import ResultStore, StoreOpenError, redact, scrub
from . import views as V

STATIC = Path(str(resources.files("bcpo_cli.serve") / "static"))
LOOPBACK_HOSTS = ["127.0.0.1", "localhost", "::1", "[::1]"]
COOKIE = "bcpo_token"
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data: blob:; connect-src 'self'; font-src 'self' data:; frame-ancestors 'none'; "
       "base-uri 'none'; form-action 'self'")
"""Only this app's own scripts, data and images (Plotly sets inline styles on its SVG)."""
SECURITY_HEADERS = [(b"content-security-policy", CSP.encode()), (b"x-content-type-options", b"nosniff"),
                    (b"referrer-policy", b"no-referrer"), (b"x-frame-options", b"DENY")]
FIGURE_TYPES = {"png": "image/png", "pdf": "application/pdf"}


def plotly_js() -> Path:
    """plotly.min.js from the installed ``plotly`` package (the ``serve`` extra)."""
    import plotly

    return Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


class Unavailable(Exception):
    """The store cannot be read now (message safe to show: no password)."""


class State:
    """The open store (reopened after a failure), a cache of computed pages keyed on the store's
    version, and one lock for the heavy computations (matplotlib is not thread-safe, and a 2-core box is
    better served one page computation at a time)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._store: ResultStore | None = None
        self._open_lock = threading.Lock()
        self.compute = threading.Lock()
        self.cache: dict[tuple, Any] = {}

    def store(self) -> ResultStore:
        s = self._store
        path = s.sqlite_path if s is not None else None
        if s is not None and path is not None and not path.exists():
            self.reset()  # the file was removed (or moved): a pooled connection would read a ghost
            raise Unavailable(f"the database file {str(path)!r} is gone")
        if s is not None:
            return s
        with self._open_lock:
            if self._store is None:
                try:
                    self._store = ResultStore(self.url, migrate=False, create=False, read_only=True)
                except (StoreOpenError, SQLAlchemyError, OSError) as e:
                    raise Unavailable(scrub(str(e), self.url)) from None
            return self._store

    def reset(self) -> None:
        with self._open_lock:
            if self._store is not None:
                self._store.close()
            self._store = None
            self.cache.clear()

    def cached(self, key: tuple, make: Callable[[], Any], keep: int = 64) -> Any:
        if key in self.cache:
            return self.cache[key]
        with self.compute:
            if key in self.cache:
                return self.cache[key]
            value = make()
            if len(self.cache) >= keep:
                self.cache.pop(next(iter(self.cache)))
            self.cache[key] = value
            return value


class BadRequest(Exception):
    pass


def _sel(request: Request, env: str | None) -> tuple[Selection, str | None]:
    q = request.query_params
    band = q.get("band") or None
    if band is not None and band not in F.BANDS:
        raise BadRequest(f"invalid band {band!r}; valid: {', '.join(F.BANDS)}")
    precision = q.get("precision") or "fp32"
    if precision not in PRECISIONS:
        raise BadRequest(f"invalid precision {precision!r}; valid: {', '.join(PRECISIONS)}")
    return Selection(env=env, arm=q.get("arm") or None, precision=precision), band


def create_app(url: str, *, token: str | None = None, loopback_only: bool = True) -> Starlette:
    """The app over the store at ``url``.  ``token``: required on every request.  ``loopback_only``:
    answer only requests whose Host is this machine's loopback name (the default bind)."""
    state = State(url)

    def api(fn: Callable[..., Any]) -> Callable[[Request], Any]:
        """A JSON endpoint: the store's failures become a 503 with a message, bad input a 400."""

        def endpoint(request: Request) -> Response:
            try:
                value = fn(request, state.store())
            except Unavailable as e:
                return JSONResponse({"error": str(e)}, status_code=503)
            except BadRequest as e:
                return JSONResponse({"error": str(e)}, status_code=400)
            except (SQLAlchemyError, OSError) as e:
                state.reset()
                return JSONResponse({"error": "cannot read the database: " + scrub(str(e), url)[:500]},
                                    status_code=503)
            if isinstance(value, Response):
                return value
            return JSONResponse(value)

        return endpoint

    def page(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    def info(request: Request, store: ResultStore) -> dict:
        from ..reports import plots as P

        return {"db": redact(url), "bands": F.BANDS, "precisions": list(PRECISIONS),
                "figures": list(P.FIGURES), "figure_types": list(FIGURE_TYPES)}

    def version(request: Request, store: ResultStore) -> dict:
        return V.version(store)

    def runs(request: Request, store: ResultStore) -> dict:
        q = request.query_params
        return {"runs": V.runs_rows(store, q.get("algo"), q.get("env"), q.get("status"), q.get("tag")),
                "filters": V.filter_choices(store)}

    def run(request: Request, store: ResultStore) -> Any:
        d = V.run_detail(store, request.path_params["ref"])
        if d is None:
            return JSONResponse({"error": f"no run {request.path_params['ref']!r}"}, status_code=404)
        return d

    def metric(request: Request, store: ResultStore) -> Any:
        rec = store.get_run(request.path_params["ref"])
        if rec is None:
            return JSONResponse({"error": f"no run {request.path_params['ref']!r}"}, status_code=404)
        key = request.query_params.get("key", "")
        if not key:
            raise BadRequest("give ?key=METRIC (one of the run's metric keys)")
        return V.metric_figure(store, rec.id, key)

    def tasks(request: Request, store: ResultStore) -> dict:
        return {"tasks": V.tasks(store)}

    def _env(request: Request, store: ResultStore, env: str | None = None) -> str:
        env = env or request.path_params["env"]
        known = [t["env"] for t in V.tasks(store)]
        if env not in known:
            raise BadRequest(f"no runs on task {env!r}; tasks with runs: {', '.join(known) or 'none'}")
        return env

    def experiment(request: Request, store: ResultStore) -> dict:
        sel, band = _sel(request, _env(request, store))
        # like the report's figures, the page counts COMPLETED runs only: it changes when one finishes or
        # gains an evaluation, not with every row a training writes
        done = V.version(store)["done"]
        return state.cached(("exp", sel, band, done), lambda: V.experiment(store, sel, band))

    def tables(request: Request, store: ResultStore) -> dict:
        sel, _ = _sel(request, _env(request, store))
        done = V.version(store)["done"]
        return state.cached(("tables", sel, done), lambda: V.tables_html(store, sel))

    def figure(request: Request, store: ResultStore) -> Response:
        from ..reports import bundle
        from ..reports import plots as P

        name, ext = request.path_params["name"], request.path_params["ext"]
        if name not in P.FIGURES:
            raise BadRequest(f"unknown figure {name!r}; valid: {', '.join(P.FIGURES)}")
        if ext not in FIGURE_TYPES:
            raise BadRequest(f"unknown figure type {ext!r}; valid: {', '.join(FIGURE_TYPES)}")
        env = request.query_params.get("env") or None
        sel, band = _sel(request, env and _env(request, store, env))

        def render() -> bytes:
            import matplotlib.pyplot as plt

            fig, _ = bundle.figure(store, name, sel, band)
            with tempfile.TemporaryDirectory() as d:
                p = Path(d) / f"{name}.{ext}"
                P.save(fig, p)
                plt.close(fig)  # type: ignore[arg-type]
                return p.read_bytes()

        try:
            data = state.cached(("fig", name, ext, sel, band, V.version(store)["done"]), render, keep=96)
        except NoData as e:
            return PlainTextResponse(f"no data for this figure: {e}", status_code=404)
        fname = f"{name}{'-' + env if env else ''}.{ext}"
        return Response(data, media_type=FIGURE_TYPES[ext],
                        headers={"Content-Disposition": f'inline; filename="{fname}"'})

    def plotly(request: Request) -> Response:
        return FileResponse(plotly_js(), media_type="text/javascript",
                            headers={"Cache-Control": "max-age=86400"})

    routes = [
        Route("/", page), Route("/runs/{ref}", page), Route("/experiments", page),
        Route("/experiments/{env}", page),
        Route("/static/plotly.min.js", plotly),
        Mount("/static", app=StaticFiles(directory=STATIC), name="static"),
        Route("/api/info", api(info)), Route("/api/version", api(version)), Route("/api/runs", api(runs)),
        Route("/api/runs/{ref}", api(run)), Route("/api/runs/{ref}/metric", api(metric)),
        Route("/api/tasks", api(tasks)), Route("/api/experiments/{env}", api(experiment)),
        Route("/api/experiments/{env}/tables", api(tables)),
        Route("/api/figures/{name}.{ext}", api(figure)),
    ]
    middleware = [Middleware(Guard, token=token)]
    if loopback_only and token is None:
        middleware.insert(0, Middleware(TrustedHostMiddleware, allowed_hosts=LOOPBACK_HOSTS))
    app = Starlette(routes=routes, middleware=middleware)
    app.state.bcpo = state
    return app


class Guard:
    """Every response gets the security headers; with a token, a request without it gets 401.  The
    token is accepted as ``?token=`` (then kept in an HttpOnly, SameSite=Strict cookie), as the cookie,
    or as ``Authorization: Bearer``; compared in constant time."""

    def __init__(self, app: ASGIApp, token: str | None = None) -> None:
        self.app, self.token = app, token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        set_cookie = False
        if self.token is not None:
            given = request.query_params.get("token")
            set_cookie = given is not None and secrets.compare_digest(given, self.token)
            ok = set_cookie or secrets.compare_digest(request.cookies.get(COOKIE, ""), self.token) or \
                secrets.compare_digest(request.headers.get("authorization", ""), f"Bearer {self.token}")
            if not ok:
                resp = PlainTextResponse("401: this bcpo serve needs its token: open the URL it printed "
                                         "(…?token=…)", status_code=401)
                await resp(scope, receive, send)
                return

        async def send_with_headers(message: dict) -> None:
            if message["type"] == "http.response.start":
                h = message.setdefault("headers", [])
                h += SECURITY_HEADERS
                if not any(k == b"cache-control" for k, _ in h):  # data is live: never from a cache
                    h.append((b"cache-control", b"no-store"))
                if set_cookie:
                    h.append((b"set-cookie", f"{COOKIE}={self.token}; HttpOnly; SameSite=Strict; "
                              "Path=/".encode()))
            await send(message)

        await self.app(scope, receive, send_with_headers)
