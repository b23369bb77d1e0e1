"""The console's web server: Starlette on uvicorn, in a thread of its own beside the engine.

Every request (page, asset, image, websocket) must carry the run's random token (``?token=``),
else it is refused (HTTP 403; a websocket is closed before it is accepted). The first page that
opens the live connection commands the run; while it stays connected every other page is
read-only (its commands are refused with the reason). The live connection carries the run's
events as they are recorded (but the per-step ``command``/``measured``/``primitive`` ones) and the
operator's state; the page sends its commands on it (:meth:`Operator.command`).
"""

from __future__ import annotations

import asyncio
import itertools
import json
import secrets
import threading
from pathlib import Path
from urllib.parse import parse_qs

import cv2
import uvicorn
from starlette.applications import Starlette
from starlette.responses import FileResponse, HTMLResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from spm.console.operator import Operator
from spm.run.record import _default

STATIC = Path(__file__).parent / "static"
QUIET_EVENTS = frozenset({"command", "measured", "primitive"})
"""Events of every motion step: in the record, not sent to the page."""
START_TIMEOUT_S = 10.0


class TokenGate:
    """ASGI middleware: a request without the right ``token`` query parameter goes no further."""

    def __init__(self, app, token: str):
        self.app, self.token = app, token

    async def __call__(self, scope, receive, send):
        if scope["type"] in ("http", "websocket"):
            given = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [""])[0]
            if not secrets.compare_digest(given.encode(), self.token.encode()):
                if scope["type"] == "websocket":
                    await send({"type": "websocket.close", "code": 1008, "reason": "no valid token"})
                    return
                await PlainTextResponse("refused: this console needs the token of its URL", status_code=403)(scope, receive, send)
                return
        await self.app(scope, receive, send)


class ConsoleServer:
    """Serves the page for one run (``run_dir``: its record folder) on ``host:port`` (0: any free port)."""

    def __init__(self, operator: Operator, run_dir: Path, host: str = "127.0.0.1", port: int = 0):
        self.operator, self.run_dir, self.host, self.port = operator, Path(run_dir).resolve(), host, port
        self.token = secrets.token_urlsafe(24)
        self.history: list[str] = []
        self._pages: dict[str, asyncio.Queue] = {}
        self._commander: str | None = None
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        operator.on_change = self._broadcast
        app = Starlette(routes=[
            Route("/", self._index),
            Route("/live.jpg", self._live),
            Route("/record/{path:path}", self._record_file),
            Mount("/static", StaticFiles(directory=STATIC)),
            WebSocketRoute("/ws", self._socket),
        ])
        config = uvicorn.Config(TokenGate(app, self.token), host=host, port=port, log_level="warning", ws="websockets-sansio", lifespan="off")
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._serve, name="spm-console", daemon=True)

    # ------------------------------------------------------------ life
    def _serve(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        await self._server.serve()

    def start(self) -> str:
        """Serve in the background; return the page's URL (with its token). Raises OSError if the
        address cannot be bound."""
        # the signals are the engine's: uvicorn (>= 0.29, Server.capture_signals) installs no handler
        # off the main thread, and this server runs on its own thread
        self._thread.start()
        for _ in range(int(START_TIMEOUT_S / 0.02)):
            if self._server.started or not self._thread.is_alive():
                break
            self._thread.join(0.02)
        if not self._server.started:
            raise OSError(f"cannot serve the console on {self.host}:{self.port}")
        self.port = self._server.servers[0].sockets[0].getsockname()[1]
        return self.url

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/?token={self.token}"

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(5.0)

    # ------------------------------------------------------------ events (the engine's thread)
    def on_event(self, event: dict) -> None:
        """A listener of the run recorder: each event to every page (and to later ones)."""
        if event.get("type") in QUIET_EVENTS:
            return
        self._broadcast({"type": "event", "event": event})

    def _broadcast(self, message: dict) -> None:
        text = json.dumps(message, default=_default)
        with self._lock:
            if message["type"] == "event":
                self.history.append(text)
            queues = list(self._pages.values())
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        for queue in queues:
            try:
                loop.call_soon_threadsafe(queue.put_nowait, text)
            except RuntimeError:  # the loop closed meanwhile
                return

    # ------------------------------------------------------------ routes
    async def _index(self, request) -> Response:
        html = (STATIC / "index.html").read_text(encoding="utf-8").replace("__TOKEN__", self.token)
        return HTMLResponse(html, headers={"Cache-Control": "no-store"})

    async def _live(self, request) -> Response:
        frame = self.operator.live_frame
        if frame is None:
            return PlainTextResponse("no frame yet", status_code=404)
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 85])
        return Response(data.tobytes(), media_type="image/jpeg", headers={"Cache-Control": "no-store"})

    async def _record_file(self, request) -> Response:
        path = (self.run_dir / request.path_params["path"]).resolve()
        if not path.is_relative_to(self.run_dir) or not path.is_file():
            return PlainTextResponse("not in this run's record", status_code=404)
        return FileResponse(path)

    async def _socket(self, ws: WebSocket) -> None:
        await ws.accept()
        page = f"page-{next(self._ids)}"
        queue: asyncio.Queue = asyncio.Queue()
        with self._lock:
            role = "commander" if self._commander is None else "viewer"
            if role == "commander":
                self._commander = page
            backlog = list(self.history)
            self._pages[page] = queue
        await ws.send_text(json.dumps({"type": "hello", "page": page, "role": role, "operator": self.operator.snapshot()}))
        for text in backlog:
            await ws.send_text(text)
        sender = asyncio.create_task(self._send_from(queue, ws))
        try:
            while True:
                await self._answer(ws, page, await ws.receive_text())
        except WebSocketDisconnect:
            pass
        finally:
            sender.cancel()
            with self._lock:
                self._pages.pop(page, None)
                if self._commander == page:
                    self._commander = None

    @staticmethod
    async def _send_from(queue: asyncio.Queue, ws: WebSocket) -> None:
        while True:
            await ws.send_text(await queue.get())

    async def _answer(self, ws: WebSocket, page: str, text: str) -> None:
        try:
            message = json.loads(text)
            action = str(message.pop("action"))
        except (ValueError, KeyError, AttributeError):
            await ws.send_text(json.dumps({"type": "refused", "reason": "a command is a JSON object with an action"}))
            return
        if self._commander != page:
            await ws.send_text(json.dumps({"type": "refused", "action": action, "reason": "this page is read-only: another page commands the run"}))
            return
        problem = self.operator.command(action, page, **{k: v for k, v in message.items() if k in ("subtask", "request", "points")})
        await ws.send_text(json.dumps({"type": "refused" if problem else "accepted", "action": action, "reason": problem}))
