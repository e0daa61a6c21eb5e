"""Damaged frames on the way from a real server to the real client: each ends in an
INVALID_DATA error naming its blob, the session goes on, the render thread keeps warping the
last good frame without GL errors, and the next intact frame is shown."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from dataclasses import replace

import moderngl
import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve

from rwarp.client.display import ClientOptions, DisplayLoop
from rwarp.client.warp import WarpPipeline
from rwarp.common.camera import Camera
from rwarp.common.codec_format import EncodedLayers
from rwarp.common.protocol import Frame, parse_server_message, serialize
from rwarp.common.session_params import SessionParams
from tests.common.codec_cases import Corruption, flip, truncate
from tests.servers import ServerUnderTest, free_port

START = Camera.look_at(
    eye=np.array([0.0, 5.0, 9.0]), target=np.array([0.0, 1.0, -1.0]), fov_y_deg=60.0
)
WAIT_S = 120.0

Damage = Corruption


def oversize(name: str) -> Damage:
    return lambda blobs: blobs.update({name: blobs[name] + b"\0" * 7})


DAMAGES: list[tuple[str, Damage]] = [
    ("depth", truncate("depth", -5)),
    ("normal", oversize("normal")),
    ("reflected_distance", flip("reflected_distance", 40)),
    ("id_flags", flip("id_flags", 0)),
    ("diffuse_color", lambda blobs: blobs.update(diffuse_color=blobs["normal"])),
]


class DamagingRelay:
    """Relays one session to a real server, damaging the frames it is told to."""

    def __init__(self, upstream: str) -> None:
        self.upstream = upstream
        self.port = free_port()
        self.damage: Damage | None = None  # done to every frame while set
        self.damaged: list[int] = []  # frame numbers damaged
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._ready = threading.Event()

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def __enter__(self) -> DamagingRelay:
        self._thread.start()
        assert self._ready.wait(10)
        return self

    def __exit__(self, *exc_info: object) -> None:
        assert self._loop is not None and self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        async with serve(self._relay, "127.0.0.1", self.port, max_size=None):
            self._ready.set()
            await self._stop.wait()

    async def _relay(self, client: ServerConnection) -> None:
        async with connect(self.upstream, max_size=None, compression=None) as server:

            async def up() -> None:
                async for message in client:
                    await server.send(message)

            async def down() -> None:
                async for message in server:
                    assert isinstance(message, bytes)
                    await client.send(self._maybe_damage(message))

            await asyncio.gather(up(), down(), return_exceptions=True)

    def _maybe_damage(self, data: bytes) -> bytes:
        message = parse_server_message(data)
        if not isinstance(message, Frame):
            return data
        damage = self.damage
        if damage is None:
            return data
        blobs = dict(message.payload.layers)
        damage(blobs)
        self.damaged.append(message.frame_number)
        payload = EncodedLayers(message.payload.width, message.payload.height, "lossless", blobs)
        return serialize(replace(message, payload=payload))


@pytest.fixture(scope="module")
def server() -> Iterator[ServerUnderTest]:
    with ServerUnderTest() as live:
        yield live


def test_damaged_frames_are_refused_by_name_and_the_last_good_one_stays(
    server: ServerUnderTest, ctx: moderngl.Context
) -> None:
    pipeline = WarpPipeline(ctx)
    session = SessionParams.tool_defaults(width=64, height=36)
    options = ClientOptions(start=START, server="", session=session)
    with DamagingRelay(server.url) as relay:
        receiver = replace(options, server=relay.url).receiver()
        loop = DisplayLoop(pipeline, receiver, 64, 36, options.warp)
        receiver.start()
        try:
            loop.send_camera(START)
            assert receiver.wait_for("frame", WAIT_S), receiver.stats()
            good = receiver.latest()
            assert good is not None
            shown = loop.step(START)  # uploads and warps the good frame
            assert shown.result is not None and not shown.result.undefined.all()
            moved = START.moved((0.2, 0.0, 0.0))
            # Damaged frames can be skipped unread (the newest frame wins): damage every frame
            # until the client has refused one.
            for name, damage in DAMAGES:
                relay.damage = damage
                deadline = time.monotonic() + WAIT_S
                while time.monotonic() < deadline:
                    frame = loop.step(moved)  # the render thread goes on all the while
                    assert ctx.error == "GL_NO_ERROR"
                    assert frame.result is not None and frame.shown is not None
                    assert frame.shown.header.frame_number not in relay.damaged
                    error = receiver.stats().error or ""
                    if f"payload.{name}:" in error:
                        break
                else:
                    raise AssertionError(f"no error for damaged {name}: {receiver.stats()}")
                relay.damage = None
                number = int(error.split()[1])  # "frame N not decoded: payload.NAME: ..."
                assert number in relay.damaged, (error, relay.damaged)
            # The session lived on and the next intact frame came through.
            last = receiver.latest()
            assert last is not None
            # Every request sent so far may have been rendered and damaged already: ask anew.
            loop.send_camera(moved)
            assert receiver.wait_for("frame", WAIT_S, after=last.number), receiver.stats()
            assert receiver.stats().connections == 1
            final = loop.step(moved)
            assert final.shown is not None and final.shown is not good
            assert final.shown.header.frame_number not in relay.damaged
            assert final.result is not None and final.result.stats()["coverage"] > 0.9
            assert ctx.error == "GL_NO_ERROR"
        finally:
            receiver.stop()
            pipeline.release()
