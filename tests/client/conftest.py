"""Fixtures of the client tests: one warp bench (raytracers + pipeline) for the session."""

from __future__ import annotations

from collections.abc import Iterator

import moderngl
import pytest

from rwarp.client.warp import WarpPipeline
from tests.client.warp_bench import Bench


@pytest.fixture(scope="session")
def shared_bench(gl_context: moderngl.Context) -> Iterator[Bench]:
    bench = Bench(gl_context, WarpPipeline(gl_context))
    yield bench
    bench.release()


@pytest.fixture
def bench(ctx: moderngl.Context, shared_bench: Bench) -> Bench:
    """The session's bench, with the GL error checks of ``ctx`` around each test."""
    return shared_bench
