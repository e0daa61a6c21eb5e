"""The FastAPI application of ``rwarp serve``, built by ``create_app(settings)``.

Endpoints: ``GET /health`` (readiness and load; HTTP 503 while the render process is
being restarted), ``GET /scenes`` (the scene names a HELLO may ask for, and the scene files
that do not load), ``GET /metrics`` (Prometheus text format, ``rwarp.server.metrics``) and the
websocket ``/ws`` (one rendering session per connection, see ``rwarp.server.session`` and
``docs/serve.md``). The render process is started by the lifespan
(or before, by ``rwarp serve``, to report a missing GL driver in one line) and stopped after
the last session closed.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Response, WebSocket
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel

from rwarp.common.protocol import PROTOCOL_VERSION
from rwarp.common.version import package_version
from rwarp.server.hub import SessionHub, public_error
from rwarp.server.settings import ServerSettings


class Health(BaseModel):
    status: str  # "ok", or "degraded" (with HTTP 503) while the render process is down
    render_process: str  # "running", "restarting" or "stopped"
    problem: str | None  # why the last render process ended, while restarting
    render_process_restarts: int
    version: str
    protocol_version: int
    sessions: int
    max_sessions: int
    pending: int
    frames_rendered: int
    renderer: str


class SceneList(BaseModel):
    scenes: list[str]
    broken: dict[str, str]  # scene files that do not load: name -> one-line error


def create_app(settings: ServerSettings, hub: SessionHub | None = None) -> FastAPI:
    """The app for ``settings``; pass ``hub`` to share it with the server that runs the app."""
    sessions = hub if hub is not None else SessionHub(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await asyncio.to_thread(sessions.start)
        try:
            yield
        finally:
            await sessions.close_all()
            await asyncio.to_thread(sessions.stop)

    app = FastAPI(
        title="rwarp",
        version=package_version(),
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )

    @app.get("/health")
    async def health(response: Response) -> Health:
        supervisor = sessions.renderer
        ok = supervisor.alive
        if not ok:
            response.status_code = 503
        return Health(
            status="ok" if ok else "degraded",
            render_process=supervisor.state,
            problem=supervisor.problem,
            render_process_restarts=supervisor.restarts,
            version=package_version(),
            protocol_version=PROTOCOL_VERSION,
            sessions=len(sessions.sessions),
            max_sessions=settings.max_sessions,
            pending=sessions.pending,
            frames_rendered=supervisor.frames_rendered,
            renderer=supervisor.renderer,
        )

    @app.get("/scenes")
    async def scenes() -> SceneList:
        listing = await asyncio.to_thread(sessions.catalog.check)
        broken = {
            name: public_error(error, settings.scene_dir) for name, error in listing.broken.items()
        }
        return SceneList(scenes=list(listing.names), broken=broken)

    @app.get("/metrics")
    async def metrics() -> Response:
        return Response(sessions.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)

    @app.websocket("/ws")
    async def session(websocket: WebSocket) -> None:
        await sessions.serve(websocket)

    return app
