"""The FastAPI application of ``rwarp serve``, built by ``create_app(settings)``.

Endpoints: ``GET /health`` (readiness and load), ``GET /scenes`` (the scene names a HELLO
may ask for) and the websocket ``/ws`` (one rendering session per connection, see
``server.session`` and ``docs/serve.md``). The render process is started by the lifespan
(or before, by ``rwarp serve``, to report a missing GL driver in one line) and stopped after
the last session closed.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib.metadata import PackageNotFoundError, version

from fastapi import FastAPI, WebSocket
from pydantic import BaseModel

from common.protocol import PROTOCOL_VERSION
from server.hub import SessionHub
from server.settings import ServerSettings


def package_version() -> str:
    try:
        return version("rwarp")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "unknown"


class Health(BaseModel):
    status: str
    version: str
    protocol_version: int
    sessions: int
    max_sessions: int
    frames_rendered: int
    renderer: str


class SceneList(BaseModel):
    scenes: list[str]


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
    async def health() -> Health:
        return Health(
            status="ok" if sessions.worker.alive else "render process stopped",
            version=package_version(),
            protocol_version=PROTOCOL_VERSION,
            sessions=len(sessions.sessions),
            max_sessions=settings.max_sessions,
            frames_rendered=sessions.worker.frames_rendered,
            renderer=sessions.worker.renderer,
        )

    @app.get("/scenes")
    async def scenes() -> SceneList:
        return SceneList(scenes=list(await asyncio.to_thread(sessions.catalog.names)))

    @app.websocket("/ws")
    async def session(websocket: WebSocket) -> None:
        await sessions.serve(websocket)

    return app
