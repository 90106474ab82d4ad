"""A local web page that shows a stream live: 3-D stick figure, joint-angle traces, uncertainty.

:class:`LiveServer` runs an aiohttp server on its own thread and event loop, bound to
``127.0.0.1`` unless told otherwise.  The streaming runner calls :meth:`LiveServer.publish` with
every chunk it writes (it is a runner listener); rows are batched and sent over a WebSocket at most
``max_msg_hz`` times a second.  The page (``live/static``: plain HTML and JavaScript, no CDN, works
offline) fetches ``/model.json`` once and draws the figure by its own forward kinematics of the
angles it receives.

WebSocket messages (JSON), server -> page:

* ``{"type": "hello", "model": {...}}`` on connect (the same as ``/model.json``);
* ``{"type": "frames", "rows": [{"i", "t", "q", "sd", "flags"}, ...], "stats": {...}}``, with ``t`` in
  seconds, ``q`` and ``sd`` in radians (``null`` where unknown), ``flags`` one bit field per joint;
* ``{"type": "end", "summary": "..."}`` when the stream ends.

Requests are served only when their ``Host`` header names this server: an IP address (``127.0.0.1``,
``[::1]``, the address bound), ``localhost``, or the host name it was bound to, with the bound port.
Any other name gets 403, so a web page on another site cannot reach the view by pointing its own
DNS name at 127.0.0.1 (DNS rebinding).  A WebSocket or other request that carries an ``Origin``
header must come from such an origin too (``http://127.0.0.1:PORT``), so another site's page cannot
open the stream either.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import math
import threading
from urllib.parse import urlsplit
import time
from importlib import resources

import numpy as np

from ..errors import SourceError
from ..model.body import BodyModel

__all__ = ["LiveServer", "model_json"]


def model_json(model: BodyModel, method: str = "") -> dict:
    """What the page needs to draw ``model``: joints (parents first) and units, metres, radians.  Each
    joint's ``axis_vectors`` (parent frame) and ``frame_rotation`` (row-major 3x3) are what the page
    turns about; ``axes`` (letters) is kept for labels.  A free root's translation is not sent (the
    frames carry angles): the page draws it at its origin."""
    return {
        "name": model.name, "method": method, "up": [float(x) for x in model.up_world],
        "dof_names": list(model.dof_names),
        "joints": [{"name": j.name, "parent": j.parent, "segment": j.segment, "origin": [float(x) for x in j.origin_m],
                    "axes": j.axes, "dof_offset": j.dof_offset, "ndof": j.ndof,
                    # the axes as unit vectors in the parent frame (letters name them in the joint's own axes
                    # frame, which for vector axes is not the parent's) and the fixed frame rotation F,
                    # row-major: R_parent_segment = R_v1(q1) R_v2(q2) ... F
                    "axis_vectors": [[float(x) for x in v] for v in j.axis_vectors],
                    "frame_rotation": [float(x) for x in np.asarray(j.frame_rotation).ravel()],
                    "limits": None if j.limits_rad is None else j.limits_rad.tolist()} for j in model.joints],
        "units": [{"name": u.name, "segment": u.segment, "position": [float(x) for x in u.position_m]}
                  for u in model.units],
    }


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name.strip("[]"))
    except ValueError:
        return False
    return True


def host_allowed(netloc: str, bound_host: str, port: int) -> bool:
    """Whether ``netloc`` (a Host header or an Origin's ``host:port``) names the server bound to
    ``bound_host``:``port``: an IP literal or ``localhost`` or the bound name, and the same port."""
    if not netloc or any(c in netloc for c in "/@ \t\r\n"):
        return False
    try:
        parts = urlsplit("//" + netloc)
        got_port = parts.port
        name = parts.hostname or ""
    except ValueError:
        return False
    if got_port is None or got_port != int(port):
        return False
    name = name.lower()
    return _is_ip(name) or name == "localhost" or name == bound_host.lower().strip("[]")


def _clean(values) -> list:
    return [None if not math.isfinite(v) else v for v in values]


class LiveServer:
    """Serve the live page for one model.

    Parameters
    ----------
    model : the body model drawn.
    host : address to bind (``127.0.0.1``: this machine only).
    port : TCP port; 0 picks a free one (see :attr:`url`).
    max_msg_hz : the most WebSocket messages per second (rows in between are batched, none skipped).
    """

    def __init__(self, model: BodyModel, host: str = "127.0.0.1", port: int = 0, method: str = "",
                 max_msg_hz: float = 50.0):
        self.model = model
        self.host = host
        try:
            self.port = int(port)
        except (TypeError, ValueError):
            raise SourceError(f"live view port '{port}' is not a whole number (0 to 65535)") from None
        if not 0 <= self.port <= 65535:
            raise SourceError(f"live view port {self.port} is outside 0 to 65535; pick another port "
                              "(0 = any free port)", option="port")
        self.model_info = model_json(model, method)
        self.min_interval = 1.0 / float(max_msg_hz)
        self._rows: list[dict] = []
        self._last_send = 0.0
        self._sent_rows = 0
        self._clients: set = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._runner = None
        self.stats: dict = {}
        self._flag_cols = [f"{j.name}_flags" for j in model.joints]

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        host = self.host if self.host not in ("0.0.0.0", "") else "127.0.0.1"
        return f"http://{host}:{self.port}/"

    def start(self) -> "LiveServer":
        from .._optional import require
        require("aiohttp", "aiohttp", "live", "the live view (--view)")
        self._thread = threading.Thread(target=self._serve, name="accmocap-live", daemon=True)
        self._thread.start()
        self._ready.wait(30)
        if self._error is not None:
            raise SourceError(f"cannot serve the live view on {self.host}:{self.port}: {self._error}; "
                              "pick another port (0 = any free port)", option="port") from None
        return self

    def _serve(self):
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._startup())
        except Exception as exc:   # OSError (port in use, no such address), OverflowError, ...
            self._error = exc
            self._ready.set()
            loop.close()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            loop.run_until_complete(self._shutdown())
            loop.close()

    async def _startup(self):
        from aiohttp import web
        app = web.Application(middlewares=[self._check_host])
        app.router.add_get("/", self._index)
        app.router.add_get("/model.json", self._model)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/static/{name}", self._static)
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = int(self._runner.addresses[0][1])

    async def _shutdown(self):
        for ws in list(self._clients):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    def close(self) -> None:
        """Stop serving (closes the pages' connections)."""
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ handlers
    def request_allowed(self, host_header: str | None, origin: str | None) -> bool:
        """The Host/Origin check of every request (see the module docstring)."""
        if not host_allowed(host_header or "", self.host, self.port):
            return False
        if origin is not None:
            if origin == "null":
                return False
            parts = urlsplit(origin)
            if parts.scheme not in ("http", "https") or not host_allowed(parts.netloc, self.host, self.port):
                return False
        return True

    @property
    def _check_host(self):
        from aiohttp import web

        @web.middleware
        async def check(request, handler):
            if not self.request_allowed(request.headers.get("Host"), request.headers.get("Origin")):
                raise web.HTTPForbidden(text="accmocap live view: this Host or Origin is not the local server "
                                             "(DNS rebinding or another site's page)")
            return await handler(request)
        return check

    async def _index(self, request):
        return self._file("index.html")

    async def _static(self, request):
        return self._file(request.match_info["name"])

    def _file(self, name: str):
        from aiohttp import web
        types = {".html": "text/html", ".js": "application/javascript", ".css": "text/css"}
        ext = name[name.rfind("."):] if "." in name else ""
        if "/" in name or "\\" in name or ext not in types:
            raise web.HTTPNotFound()
        res = resources.files("accmocap") / "live" / "static" / name
        if not res.is_file():
            raise web.HTTPNotFound()
        return web.Response(body=res.read_bytes(), content_type=types[ext], headers={"Cache-Control": "no-store"})

    async def _model(self, request):
        from aiohttp import web
        return web.json_response(self.model_info)

    async def _ws(self, request):
        from aiohttp import web
        ws = web.WebSocketResponse(heartbeat=20)
        await ws.prepare(request)
        self._clients.add(ws)
        try:
            await ws.send_str(json.dumps({"type": "hello", "model": self.model_info}))
            async for _ in ws:   # the page sends nothing we need; keep the connection until it closes
                pass
        finally:
            self._clients.discard(ws)
        return ws

    @property
    def clients(self) -> int:
        return len(self._clients)

    # ------------------------------------------------------------------ publishing (runner thread)
    def publish(self, table) -> None:
        """A runner listener: queue the chunk's rows, send when ``max_msg_hz`` allows."""
        sd = table.sd_rad
        flags = np.column_stack([table.extra[c] for c in self._flag_cols]).tolist() if self._flag_cols else None
        t = table.time_s.tolist()
        q = table.q_rad.tolist()
        sdl = sd.tolist() if sd is not None else None
        for i in range(len(t)):
            self._rows.append({"i": self._sent_rows + len(self._rows), "t": t[i], "q": _clean(q[i]),
                               "sd": None if sdl is None else _clean(sdl[i]),
                               "flags": None if flags is None else flags[i]})
        now = time.perf_counter()
        if now - self._last_send >= self.min_interval:
            self.flush()

    def flush(self) -> None:
        if not self._rows or self._loop is None:
            return
        rows, self._rows = self._rows, []
        self._sent_rows += len(rows)
        self._last_send = time.perf_counter()
        self._send({"type": "frames", "rows": rows, "stats": self.stats})

    def end(self, summary_text: str) -> None:
        self.flush()
        self._send({"type": "end", "summary": summary_text})

    def _send(self, msg: dict) -> None:
        if self._loop is None or not self._loop.is_running():
            return
        text = json.dumps(msg)
        asyncio.run_coroutine_threadsafe(self._broadcast(text), self._loop)

    async def _broadcast(self, text: str):
        for ws in list(self._clients):
            try:
                await ws.send_str(text)
            except (ConnectionError, RuntimeError):
                self._clients.discard(ws)
