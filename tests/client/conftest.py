"""Fixtures of the client tests: one warp bench (raytracers + pipeline) for the session, and
a virtual X display for the window's tests."""

from __future__ import annotations

import os
import shutil
import subprocess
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


def start_xvfb() -> tuple[subprocess.Popen[bytes], str]:
    """Xvfb on a display number it picks itself (``-displayfd``: written once it is ready)."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install xvfb; make test does as root)")
    read_end, write_end = os.pipe()
    process = subprocess.Popen(
        [xvfb, "-displayfd", str(write_end), "-screen", "0", "800x600x24", "-nolisten", "tcp"],
        pass_fds=(write_end,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write_end)
    with os.fdopen(read_end) as pipe:
        number = pipe.readline().strip()  # blocks until the server accepts clients
    if not number:
        process.kill()
        process.wait()
        pytest.fail("Xvfb did not start")
    return process, f":{number}"


@pytest.fixture
def display() -> Iterator[str]:
    process, name = start_xvfb()
    yield name
    process.terminate()
    process.wait(timeout=10)
