"""The live view's web server: the page, its JSON API and the controls, in a thread of its own.

    GET  /                     the page (plain HTML, JS and canvas; nothing vendored)
    GET  /api/info             the run: protocol, duration, stations, keep-out, theory's thresholds, mode
    GET  /api/status[?since=K] t_s, tick, alpha_per_L, centre_height_L, state, safety, segment, ...
                               (and the history rows from tick K on)
    GET  /api/tick/latest      the newest tick's per-station arrays (``/api/tick/K`` for a recorded one)
    GET  /api/history?since=K  (t_s, alpha, alpha measured, centre height) rows from tick K on
    GET  /api/frame/visible.png?tick=K, /api/frame/thermal.png?tick=K
    GET  /api/view?after=K&since=H[&tick=T][&page=ID]
                               the page's one request a tick (see :func:`view_parts`); ID names
                               the page, for the status's count of pages viewing
    POST /api/control/{pause,resume,stop}

Access: on a loopback address every request is served; on any other address each request
must carry the token printed at start (``?token=...`` or the ``X-Labctl-Token`` header),
else 403. Controls of a recorded session are refused (409); an unknown one is a 404; a
control that is not a POST is a 405. Errors never reach the loop: it only ever sees
commands through :class:`labctl.loop.OperatorCommands`.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import hmac
import json
import ipaddress
import secrets
import socket
import struct
import threading
import time
from importlib import resources

import cv2
import numpy as np

from labctl.errors import UsageError

STATIC = ("index.html", "app.js", "style.css")
#: /api/view waits at most this long for a tick newer than the page's (then answers the status alone)
VIEW_WAIT_S = 1.0
#: the frames of /api/view: JPEG of this quality (a grey 480 x 270 frame: ~11 kB in 0.2 ms)
VIEW_JPEG_QUALITY = 88
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".css": "text/css"}


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); UsageError naming the value if it is not one."""
    host, _, port = str(text).rpartition(":")
    host = host.strip("[]") or default_host
    try:
        port_n = int(port)
    except ValueError:
        port_n = -1
    if not 0 <= port_n <= 65535:
        raise UsageError(f"--live {text}: expected [HOST:]PORT with PORT in 0..65535")
    return host, port_n


def check_port(port: int, where: str) -> int:
    """``port`` if it is a TCP port (0..65535; 0: any free one); UsageError ``WHERE: must be
    0-65535`` otherwise (``where``: the option as the user gave it, e.g. ``--port 99999``)."""
    if not 0 <= int(port) <= 65535:
        raise UsageError(f"{where}: must be 0-65535")
    return int(port)


def listen_socket(host: str, port: int, where: str) -> socket.socket:
    """A TCP socket bound to host:port and listening (non-blocking, for the server's event
    loop). UsageError naming ``where`` (the option as given) when it cannot be: ``address
    already in use``, or the host cannot be listened on and why."""
    check_port(port, where)
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                          flags=socket.AI_PASSIVE)[0]
    except socket.gaierror as exc:
        raise UsageError(f"{where}: cannot listen on {host} ({exc.strerror})") from None
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn binds
        sock.bind(addr)
        sock.listen(2048)
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise UsageError(f"{where}: address already in use") from None
        raise UsageError(f"{where}: cannot listen on {host} ({exc.strerror or exc})") from None
    return sock


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _PerTick:
    """What a tick's responses encode to, made once whatever the number of viewers (the
    server's share of the GIL is what the loop feels): the newest few ticks' bytes."""

    def __init__(self, keep: int = 4):
        self._lock = threading.Lock()
        self._items: dict[tuple[int, str], bytes | None] = {}
        self._keep = keep

    def get(self, view, kind: str, make):
        key = (view.tick, kind)  # a tick's view never changes (live: made once; recorded: read back)
        with self._lock:
            if key in self._items:
                return self._items[key]
        value = make()
        with self._lock:
            self._items[key] = value
            while len(self._items) > 3 * self._keep:
                self._items.pop(next(iter(self._items)))
        return value


class _Pages:
    """The pages viewing: for each page id (``/api/view?page=ID``), when it last asked and
    how many new ticks it was sent (each one it draws)."""

    #: a page that asked within this many s is viewing
    RECENT_S = 3.0

    def __init__(self, keep: int = 64):
        self._seen: dict[str, list[float]] = {}  # id -> [last request (monotonic s), ticks sent]
        self._keep = keep
        self._gone_sent = 0

    def saw(self, page: str | None, sent_tick: bool) -> None:
        if page is None:
            return
        entry = self._seen.setdefault(page, [0.0, 0])
        entry[0] = time.monotonic()
        entry[1] += sent_tick
        if len(self._seen) > self._keep:  # forget the longest silent
            oldest = min(self._seen, key=lambda k: self._seen[k][0])
            self._gone_sent += self._seen.pop(oldest)[1]

    def as_json(self) -> dict:
        now = time.monotonic()
        return {"viewing": sum(now - last < self.RECENT_S for last, _ in self._seen.values()),
                "ticks_sent": self._gone_sent + sum(int(n) for _, n in self._seen.values())}


def build_app(source, token: str | None):
    """The Starlette application over a view source (LiveBuffer or SessionSource)."""
    encoded = _PerTick()
    pages = _Pages()
    from starlette.applications import Starlette
    from starlette.middleware import Middleware
    from starlette.requests import Request
    from starlette.responses import JSONResponse, Response
    from starlette.routing import Route

    class TokenCheck:
        """Every request: the token (if the bind needs one), then tell the source a viewer asked.
        Plain ASGI (Starlette's BaseHTTPMiddleware costs a task group per request)."""

        def __init__(self, app):
            self.app = app

        async def __call__(self, scope, receive, send):
            if scope["type"] == "http":
                if token is not None:
                    request = Request(scope)
                    given = request.query_params.get("token") or request.headers.get("x-labctl-token") or ""
                    if not hmac.compare_digest(given.encode(), token.encode()):
                        refused = JSONResponse({"error": "a token is required on this address"}, status_code=403)
                        await refused(scope, receive, send)
                        return
                source.touch()
            await self.app(scope, receive, send)

    def static(name: str):
        data = resources.files("labctl.live").joinpath("static", name).read_bytes()
        media = _TYPES[name[name.rindex("."):]]

        async def endpoint(request: Request):
            return Response(data, media_type=media, headers={"Cache-Control": "no-cache"})
        return endpoint

    def tick_of(request: Request, key: str = "tick"):
        raw = request.path_params.get(key) if key in request.path_params else request.query_params.get(key)
        if raw in (None, "", "latest"):
            return None
        try:
            k = int(raw)
        except ValueError:
            raise _BadRequest(f"{key} must be an integer or 'latest', got {raw!r}")
        if k < 0:
            raise _BadRequest(f"{key} must be >= 0, got {k}")
        return k

    def view_of(request: Request):
        """(the tick view the request names, None) or (None, its 400 / 404 response)."""
        try:
            view = source.tick_at(tick_of(request))
        except _BadRequest as exc:
            return None, JSONResponse({"error": str(exc)}, status_code=400)
        if view is None:
            return None, JSONResponse({"error": "no tick yet"}, status_code=404)
        return view, None

    async def info(request: Request):
        return JSONResponse(source.info.as_json())

    async def status(request: Request):
        await source.fresh()
        body = source_status(source)
        body["pages"] = pages.as_json()
        if "since" in request.query_params:  # the page's one request a cycle: the new history rows too
            try:
                since = max(0, int(request.query_params["since"]))
            except ValueError:
                return JSONResponse({"error": "since must be an integer"}, status_code=400)
            body["history"] = {"since": since, "rows": _rows(source.history(since))}
        return JSONResponse(body)

    async def tick(request: Request):
        if request.path_params.get("tick") in (None, "latest"):
            await source.fresh()
        view, refused = view_of(request)
        if refused is not None:
            return refused
        body = encoded.get(view, "json", lambda: json.dumps(view.as_json(thermal_stations(source, view)),
                                                            allow_nan=False).encode())
        return Response(body, media_type="application/json")

    async def history(request: Request):
        try:
            since = int(request.query_params.get("since", "0"))
        except ValueError:
            return JSONResponse({"error": "since must be an integer"}, status_code=400)
        rows = source.history(max(0, since))
        return JSONResponse({"since": max(0, since), "rows": _rows(rows)})

    async def frame(request: Request):
        which = request.path_params["which"]
        view, refused = view_of(request)
        if refused is not None:
            return refused
        png = encoded.get(view, which, lambda: encode_frame(view, which)) if which in ("visible", "thermal") else None
        if png is None:
            return JSONResponse({"error": f"no {which} frame in this tick"}, status_code=404)
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def page_view(request: Request):
        try:
            after = int(request.query_params.get("after", "-1"))
            since = max(0, int(request.query_params.get("since", "0")))
            want = tick_of(request)
        except (ValueError, _BadRequest) as exc:
            return JSONResponse({"error": f"after, since and tick must be integers: {exc}"}, status_code=400)
        page = request.query_params.get("page")
        if page is not None and not (0 < len(page) <= 32 and page.isalnum()):
            return JSONResponse({"error": f"page must be 1-32 letters or digits, got {page[:40]!r}"}, status_code=400)
        if want is None:  # the newest tick: wait for one newer than the page's, a few ticks at most
            t0 = time.monotonic()
            while not source.finished and time.monotonic() - t0 < VIEW_WAIT_S:
                newest = source.latest()
                if newest is not None and newest.tick > after:
                    break
                await asyncio.sleep(0.02)
                source.touch()  # the server process: takes the loop's new view, asks for the next
        view = source.tick_at(want)
        status = source_status(source)
        status["history"] = {"since": since, "rows": _rows(source.history(since))}
        fresh = view is not None and view.tick != after
        pages.saw(page, fresh)
        status["pages"] = pages.as_json()
        parts = [json.dumps(status, allow_nan=False).encode()]
        if fresh:
            parts += encoded.get(view, "view", lambda: view_parts(source, view))
        return Response(_framed(parts), media_type="application/octet-stream", headers={"Cache-Control": "no-store"})

    async def control(request: Request):
        name = request.path_params["name"]
        if name not in ("pause", "resume", "stop"):
            return JSONResponse({"error": f"unknown control {name!r}: pause, resume or stop"}, status_code=404)
        if not source.controllable:
            return JSONResponse({"error": "this view cannot steer: the session is recorded or the run ended"},
                                status_code=409)
        source.control(name)
        return JSONResponse({"accepted": name, "takes_effect": "at the next tick"}, status_code=202)

    routes = [Route(f"/{'' if n == 'index.html' else n}", static(n)) for n in STATIC]
    routes += [
        Route("/api/info", info), Route("/api/status", status), Route("/api/history", history),
        Route("/api/tick/{tick}", tick), Route("/api/frame/{which:str}.png", frame), Route("/api/view", page_view),
        Route("/api/control/{name:str}", control, methods=["POST"]),
    ]
    return Starlette(routes=routes, middleware=[Middleware(TokenCheck)])


class _BadRequest(ValueError):
    pass


def source_status(source) -> dict:
    """What /api/status answers (see the module docstring)."""
    view = source.latest()
    info = source.info
    status = {"mode": info.mode, "protocol": info.protocol, "finished": bool(source.finished),
              "exit_status": source.exit_status, "paused": bool(getattr(source, "paused", False)),
              "n_ticks": source.n_ticks()}
    if view is None:
        return {**status, "tick": None}
    j = view.scalars_json()
    return {**status, "tick": view.tick, "t_s": j["t_s"], "alpha_per_L": j["alpha_per_L"],
            "alpha_measured_per_L": j["alpha_measured_per_L"], "centre_height_L": j["centre_height_L"],
            "state": j["state"], "safety": j["safety"], "segment": view.segment, "segment_kind": view.segment_kind,
            "time_left_s": None if view.t_s is None else max(0.0, info.duration_s - float(view.t_s)),
            "compute_ms": j["compute_ms"], "late_ticks": view.extra.get("late_ticks", 0),
            "frames_dropped": view.extra.get("frames_dropped"),
            "transitions": list(getattr(source, "transitions", []))[-20:]}


def thermal_stations(source, view) -> np.ndarray | None:
    """The stations in thermal pixels (n, 2), through the calibration, or None."""
    cal = getattr(source, "calibration", None)
    if cal is None or view.thermal is None:
        return None
    xy = np.asarray(view.stations["track_xy_px"], dtype=np.float64)
    ok = np.all(np.isfinite(xy), axis=1)
    out = np.full(xy.shape, np.nan)
    if ok.any():
        with contextlib.suppress(ValueError):
            out[ok] = cal.visible_to_thermal(xy[ok])
    return out


def frame_image(view, which: str) -> np.ndarray | None:
    """The tick's visible frame (grey, downscaled) or its thermal frame colour-mapped over
    its 1-99.5 % range (BGR uint8), or None if the tick has none."""
    if which == "visible":
        return view.visible
    if which != "thermal" or view.thermal is None:
        return None
    t = np.asarray(view.thermal, dtype=np.float32)
    finite = t[np.isfinite(t)]
    lo, hi = (np.percentile(finite, [1, 99.5]) if finite.size else (0.0, 1.0))
    scaled = np.clip((np.nan_to_num(t, nan=lo) - lo) / max(hi - lo, 1e-6), 0, 1)
    return cv2.applyColorMap((255 * scaled).astype(np.uint8), cv2.COLORMAP_INFERNO)


def encode_frame(view, which: str) -> bytes | None:
    """The tick's visible or thermal frame (:func:`frame_image`) as PNG (lossless: scripts)."""
    img = frame_image(view, which)
    if img is None:
        return None
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    return buf.tobytes() if ok else None


def view_parts(source, view) -> list[bytes]:
    """What /api/view adds after the status for a tick the page has not drawn: the tick's
    JSON (as /api/tick/K), then its visible and thermal frames as JPEG (each b"" if the tick
    has none; JPEG: a tenth of the bytes of PNG on a noisy camera frame, ten times faster to
    make). Made once a tick, whatever the number of pages."""
    tick_json = json.dumps(view.as_json(thermal_stations(source, view)), allow_nan=False).encode()
    frames = []
    for which in ("visible", "thermal"):
        img = frame_image(view, which)
        ok, buf = ((False, None) if img is None
                   else cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, VIEW_JPEG_QUALITY]))
        frames.append(buf.tobytes() if ok else b"")
    return [tick_json, *frames]


def _framed(parts: list[bytes]) -> bytes:
    """The body of /api/view: each part as a little-endian uint32 length, then its bytes
    (status JSON, then, for a new tick, tick JSON, visible JPEG, thermal JPEG)."""
    return b"".join(struct.pack("<I", len(p)) + p for p in parts)


def _rows(a: np.ndarray) -> list:
    a = np.round(np.asarray(a, dtype=np.float64), 6)
    obj = a.astype(object)
    obj[~np.isfinite(a)] = None
    return obj.tolist()


class LiveServer:
    """Serves a view source on host:port from a daemon thread (uvicorn).

    host: 127.0.0.1 by default; any non-loopback address gets a random token that every
    request must carry (:attr:`token`, printed by the CLI with :attr:`url`). token: "auto"
    (that rule), or a given one (None only on loopback).
    """

    def __init__(self, source, host: str = "127.0.0.1", port: int = 8765, token: str | None = "auto",
                 where: str | None = None):
        try:
            import uvicorn
        except ImportError as exc:  # pragma: no cover - the extra is part of the main install
            raise UsageError("--live needs the live extra: pip install '.[live]'") from exc
        self.source = source
        self.host = host
        #: the option as the user gave it, for messages ("--port 8123"; default "--live HOST:PORT")
        self.where = where or f"--live {host}:{port}"
        check_port(port, self.where)
        if token == "auto":
            token = None if is_loopback(host) else secrets.token_urlsafe(16)
        elif token is None and not is_loopback(host):
            raise UsageError(f"{self.where}: an address other than loopback needs a token")
        self.token = token
        config = uvicorn.Config(build_app(source, self.token), host=host, port=port, log_level="warning",
                                access_log=False, lifespan="off")
        self._server = _ThreadServer(config)
        self._socket: socket.socket | None = None
        self._failure: BaseException | None = None
        self._thread = threading.Thread(target=self._serve, name="labctl-live", daemon=True)

    def _serve(self) -> None:
        try:
            self._server.run(sockets=[self._socket])
        except BaseException as exc:  # noqa: BLE001 - said by start(), not as a thread's traceback
            self._failure = exc

    def start(self, timeout_s: float = 10.0) -> "LiveServer":
        """Listen (UsageError naming the option when the address cannot be had: checked
        before the server's thread starts), then serve from the thread."""
        self._socket = listen_socket(self.host, self._server.config.port, self.where)
        self._thread.start()
        t0 = time.monotonic()
        while not self._server.started:
            if not self._thread.is_alive():
                why = f" ({' '.join(str(self._failure).split())})" if self._failure is not None else ""
                self._close_socket()
                raise UsageError(f"{self.where}: the live view could not start{why}")
            if time.monotonic() - t0 > timeout_s:
                raise UsageError(f"{self.where}: the live view did not start in {timeout_s:g} s")
            time.sleep(0.01)
        return self

    def _close_socket(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    @property
    def port(self) -> int:
        servers = getattr(self._server, "servers", None) or []
        for srv in servers:
            for sock in srv.sockets:
                return int(sock.getsockname()[1])
        return int(self._server.config.port)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    def stop(self, timeout_s: float = 5.0) -> None:
        self._server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        self._close_socket()


class _ThreadServer:
    """uvicorn.Server that leaves the process's signal handlers to the loop."""

    def __new__(cls, config):
        import uvicorn

        class Server(uvicorn.Server):
            @contextlib.contextmanager
            def capture_signals(self):
                yield

            def install_signal_handlers(self) -> None:
                pass

        return Server(config)
