"""``skillcell web``: the operator's page, served over HTTP by the standard library, fed live by
Server-Sent Events from a bus client of the cell (it never touches the simulator). With the
config's ``web: {watch_token: true}`` the page's data (scene, stream, meshes) needs the token too;
its files (the page's code) do not, so that it can ask for it."""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any

from skillcell.bus.remote import Remote
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.links import ArmPoses, urdf_meshes
from skillcell.planning.gtn import load_gtn
from skillcell.web.access import TOKEN_HEADER, WatchGate
from skillcell.web.controls import (
    MAX_TOKEN,
    TOKEN_ENV,
    Controls,
    ProblemGoals,
    Refused,
    cell_token,
)
from skillcell.web.feed import Feed
from skillcell.web.scene import scene

MAX_BODY = 4096  # bytes of a control request
KEEPALIVE_S = 10.0  # s between two comments on an idle stream
TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".obj": "text/plain; charset=utf-8",
    ".png": "image/png",
    ".json": "application/json",
}
POLICY = (
    "default-src 'self'; img-src 'self' data: blob:; style-src 'self'; "
    "connect-src 'self'; frame-ancestors 'none'"
)


def _static() -> dict[str, bytes]:
    """The page's files (``skillcell.web/static``), read once: the only files served by name."""
    folder = resources.files("skillcell.web").joinpath("static")
    return {f.name: f.read_bytes() for f in folder.iterdir() if f.is_file()}


class Page:
    """What the handler serves: the static files, the robot's meshes, the scene, the live feed
    and the controls; ``gate``: who may watch."""

    def __init__(
        self, scene_json: bytes, meshes: dict[str, Path], feed: Feed, controls: Controls,
        gate: WatchGate,
    ) -> None:
        self.static, self.scene, self.meshes = _static(), scene_json, meshes
        self.feed, self.controls, self.gate = feed, controls, gate


def handler(page: Page) -> type[BaseHTTPRequestHandler]:
    """The request handler class serving ``page``."""

    class Handler(BaseHTTPRequestHandler):
        server_version = "skillcell-web"
        protocol_version = "HTTP/1.1"

        def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base's name)
            if args and str(args[1])[:1] in "45":
                sys.stderr.write(f"web: {self.address_string()} {format % args}\n")

        def _send(self, code: int, body: bytes, kind: str, cache: bool = False,
                  cookie: str | None = None) -> None:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            if cookie is not None:
                self.send_header("Set-Cookie", cookie)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Content-Security-Policy", POLICY)
            self.send_header("X-Content-Type-Options", "nosniff")
            kept = "private, max-age=3600" if page.gate.closed else "max-age=3600"
            self.send_header("Cache-Control", kept if cache else "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, code: int, message: dict[str, Any]) -> None:
            self._send(code, json.dumps(message).encode(), TYPES[".json"])

        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            path = self.path.split("?", 1)[0]
            name = "index.html" if path == "/" else path.removeprefix("/static/")
            if path.startswith("/static/") or path == "/":
                if name in page.static:
                    return self._send(
                        200,
                        page.static[name],
                        TYPES.get(Path(name).suffix, "text/plain"),
                        cache=name != "index.html",
                    )
                return self._json(404, {"error": f"no such page: {path[:100]}"})
            if not page.gate.admits(self.headers):
                why = ("the token is not the cell's" if self.headers.get(TOKEN_HEADER)
                       else "watching this cell needs its token (enter it on the page)")
                return self._json(403, {"error": f"refused: {why}", "watch_token": True})
            if path.startswith("/robot/") and path.removeprefix("/robot/") in page.meshes:
                mesh = page.meshes[path.removeprefix("/robot/")]
                return self._send(200, mesh.read_bytes(), TYPES[".obj"], cache=True)
            elif path == "/api/scene":
                cookie = page.gate.cookie() if page.gate.holds_token(self.headers) else None
                return self._send(200, page.scene, TYPES[".json"], cookie=cookie)
            elif path == "/api/stream":
                return self._stream()
            self._json(404, {"error": f"no such page: {path[:100]}"})

        def _stream(self) -> None:
            pipe = page.feed.hub.join()
            if pipe is None:
                return self._json(503, {"error": "too many pages open on this cell"})
            try:
                self.send_response(200)
                self.send_header("Content-Type", "text/event-stream")
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self._event(json.dumps(page.feed.snapshot()))
                while True:
                    try:
                        text = pipe.get(timeout=KEEPALIVE_S)
                    except queue.Empty:
                        self.wfile.write(b": alive\n\n")
                        self.wfile.flush()
                        continue
                    if text is None:  # fell behind: dropped, the page reconnects
                        return
                    self._event(text)
            except (BrokenPipeError, ConnectionResetError):
                return
            finally:
                page.feed.hub.leave(pipe)
                self.close_connection = True

        def _event(self, text: str) -> None:
            self.wfile.write(b"data: " + text.encode() + b"\n\n")
            self.wfile.flush()

        def do_POST(self) -> None:  # noqa: N802 (http.server's name)
            if self.path != "/api/control":
                return self._json(404, {"error": f"no such control: {self.path[:100]}"})
            try:
                length = int(self.headers.get("Content-Length", ""))
            except ValueError:
                return self._json(411, {"error": "a control needs a Content-Length"})
            if not 0 <= length <= MAX_BODY:
                return self._json(413, {"error": f"a control is at most {MAX_BODY} bytes"})
            body = self.rfile.read(length)
            token = self.headers.get(TOKEN_HEADER, "")[: MAX_TOKEN + 1]
            try:
                answer = page.controls.act(body, token)
            except Refused as e:
                return self._json(e.status, {"error": str(e)})
            except SkillcellError as e:
                return self._json(HTTPStatus.BAD_REQUEST, {"error": str(e)})
            self._json(200, answer)

    return Handler


class WebServer:
    """The page of ``cell`` on ``address:port`` (port 0: any free one), commanding as
    ``operator``, its GTN drawn from ``gtn``. Serves from a thread until :meth:`close`."""

    def __init__(
        self,
        cell: Cell,
        gtn: Path,
        *,
        address: str = "127.0.0.1",
        port: int = 8080,
        operator: str | None = None,
        token: str | None = None,
    ) -> None:
        meshes = urdf_meshes(cell.robot.model)
        graph = load_gtn(gtn, cell)
        self.token, self.generated = (token, False) if token else cell_token(dict(os.environ))
        self.remote = Remote(cell, operator=operator)
        self.goals = ProblemGoals(cell.path)
        self.feed = Feed(self.remote, ArmPoses(cell, [m.link for m in meshes]))
        info = scene(cell, meshes, graph)
        info["operator"] = self.remote.operator
        files = {m.mesh: cell.robot.model.parent / m.mesh for m in meshes}
        page = Page(
            json.dumps(info).encode(),
            files,
            self.feed,
            Controls(self.remote, self.token, self.goals),
            WatchGate(self.token if cell.web.watch_token else None),
        )
        try:
            self.httpd = ThreadingHTTPServer((address, port), handler(page))
        except OSError as e:
            self._close_bus()
            raise SkillcellError(
                f"cannot serve on {address}:{port}: {e.strerror}", field="--port", value=port
            ) from None
        self.httpd.daemon_threads = True
        self.address, self.port = self.httpd.server_address[:2]
        self._thread = threading.Thread(
            target=self.httpd.serve_forever, name="skillcell-web", daemon=True
        )
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.address}:{self.port}/"

    def _close_bus(self) -> None:
        self.feed.close()
        self.goals.close()
        self.remote.close()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self._close_bus()

    def __enter__(self) -> WebServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(cell: Cell, gtn: Path, *, address: str, port: int, operator: str | None,
          parent: int | None = None) -> int:
    """``skillcell web``: serve until SIGINT/SIGTERM (or, with ``parent``, until that process is
    gone)."""
    from skillcell.operate import until_signalled, watch_parent

    stop = threading.Event()
    until_signalled(stop)
    if parent is not None:
        watch_parent(parent, stop)
    with WebServer(cell, gtn, address=address, port=port, operator=operator) as web:
        print(
            f"skillcell web: {cell.name} on {web.url} (GTN {gtn}; state to the page at "
            f"{web.feed.rates()['page_hz']:g} Hz; commands as {web.remote.operator})",
            flush=True,
        )
        if cell.web.watch_token:
            print("watching needs the token too (the config's web.watch_token)", flush=True)
        if web.generated:
            print(f"no {TOKEN_ENV} set: the token for control is {web.token}", flush=True)
        while not stop.wait(0.5):
            pass
    return 0
