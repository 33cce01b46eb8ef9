"""``grasp console``: the paper's operator interface as a web page, one more client of the bus.

The page (static/, plain HTML and JavaScript, no build step, nothing fetched at run time)
opens one WebSocket: binary messages are JPEG frames, text messages JSON events (state,
health, progress, results, errors). Each browser gets only the latest frame: a slow one
skips frames instead of queueing them. Buttons POST to /api/*; an action either answers at
once (reset, stop) or runs in the background and reports through events (pick, acquire,
retrain). Binds 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
from collections import deque
from collections.abc import AsyncIterator
from pathlib import Path

import zenoh
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import GRIPPER_NAMES, OBJECT_NAMES
from grasp_operator.console.bridge import Bridge, Event

log = logging.getLogger("grasp-console")
STATIC = Path(__file__).parent / "static"


class Viewer:
    """One browser: the events not yet sent, and whether a newer frame waits."""

    def __init__(self) -> None:
        self.events: deque[Event] = deque(maxlen=500)
        self.frame_dirty = False
        self.wake = asyncio.Event()


class Console:
    """The bridge, the browsers watching, and the handlers of the page's requests."""

    def __init__(self, session: zenoh.Session, detect_hz: float, data_dir: str) -> None:
        self.viewers: set[Viewer] = set()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.data_dir = data_dir
        self.bridge = Bridge(session, self.emit, self.frame_ready, detect_hz=detect_hz)

    def emit(self, event: Event) -> None:
        """An event for every browser (called from bus threads: handed to the event loop)."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._push, event)

    def frame_ready(self) -> None:
        """A new JPEG: each browser sends the newest one when it is ready for it."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._push, None)

    def _push(self, event: Event | None) -> None:
        for v in self.viewers:
            if event is None:
                v.frame_dirty = True
            else:
                v.events.append(event)
            v.wake.set()

    async def websocket(self, ws: WebSocket) -> None:
        """One browser's stream: pending events, then the newest frame, as they come."""
        await ws.accept()
        v = Viewer()
        self.viewers.add(v)
        hello = {"type": "hello", "objects": list(OBJECT_NAMES), "grippers": list(GRIPPER_NAMES)}
        v.events.extend([hello, self.bridge.last_health or {"type": "health", "services": {}}])
        v.frame_dirty = bool(self.bridge.jpeg)
        v.wake.set()
        try:
            while True:
                await v.wake.wait()
                v.wake.clear()
                while v.events:
                    await ws.send_text(json.dumps(v.events.popleft()))
                if v.frame_dirty:  # only the newest frame, however many arrived meanwhile
                    v.frame_dirty = False
                    await ws.send_bytes(self.bridge.jpeg)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            self.viewers.discard(v)

    async def api(self, request: Request) -> JSONResponse:
        """POST /api/<action>: the answer, or the error in words with its code."""
        action = request.path_params["action"]
        try:
            body = await request.json() if await request.body() else {}
            if not isinstance(body, dict):
                raise BusError(ErrorCode.BAD_REQUEST, "the request body must be a JSON object")
            return JSONResponse({"ok": True, **(await self._act(action, body))})
        except BusError as err:
            return JSONResponse(
                {"ok": False, "error": {"code": str(err.code), "message": err.message}},
                status_code=409 if err.code == ErrorCode.BUSY else 400,
            )
        except (ValueError, TypeError, KeyError) as err:
            return JSONResponse(
                {"ok": False, "error": {"code": "bad_request", "message": f"bad request: {err}"}},
                status_code=400,
            )

    async def _act(self, action: str, body: dict) -> dict:
        b = self.bridge
        if action == "reset":
            seed = int(body.get("seed", 0))
            return await run_in_threadpool(b.reset, seed, body.get("gripper") or None)
        if action == "stop":
            return await run_in_threadpool(b.stop)
        if action == "pick":
            obj = str(body.get("object", ""))
            if obj not in OBJECT_NAMES:
                raise BusError(ErrorCode.BAD_REQUEST, f"unknown object {obj!r}")
            b.run_in_background("pick", lambda: b.pick(obj))
            return {"started": "pick", "object": obj}
        if action == "acquire":
            n = int(body.get("n", 50))
            if not 1 <= n <= 5000:
                raise BusError(ErrorCode.BAD_REQUEST, f"N must be in 1..5000, got {n}")
            out = f"{self.data_dir}/acquired"
            b.run_in_background("acquire", lambda: b.acquire(n, int(body.get("seed", 50_000)), out))
            return {"started": "acquire", "n": n, "out": out}
        if action == "retrain":
            epochs = int(body.get("epochs", 15))
            mae = body.get("accept_mae")
            mae = None if mae is None else float(mae)
            data, out = f"{self.data_dir}/acquired", f"{self.data_dir}/angle-retrained"
            b.run_in_background("retrain", lambda: b.retrain(data, epochs, mae, out))
            return {"started": "retrain", "epochs": epochs}
        raise BusError(ErrorCode.BAD_REQUEST, f"unknown action {action!r}")

    def app(self) -> Starlette:
        """The page, its static files, the API and the WebSocket."""

        async def index(_request: Request) -> FileResponse:
            return FileResponse(STATIC / "index.html")

        @contextlib.asynccontextmanager
        async def lifespan(_app: Starlette) -> AsyncIterator[None]:
            self.loop = asyncio.get_running_loop()
            yield

        return Starlette(
            routes=[
                Route("/", index),
                Route("/api/{action}", self.api, methods=["POST"]),
                WebSocketRoute("/ws", self.websocket),
                Mount("/static", StaticFiles(directory=STATIC), name="static"),
            ],
            lifespan=lifespan,
        )


def serve(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Serve the console until Ctrl-C / SIGTERM."""
    import uvicorn

    console = Console(session, args.detect_hz, args.data_dir)
    print(f"grasp console: http://{args.host}:{args.port}/", flush=True)
    try:
        uvicorn.run(console.app(), host=args.host, port=args.port, log_level="warning")
    finally:
        console.bridge.close()
    return {"served": f"http://{args.host}:{args.port}/"}
