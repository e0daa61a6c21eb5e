"""Shared fixtures: one EGL context for the whole session (creating one costs ~0.3 s)."""

from __future__ import annotations

from collections.abc import Iterator

import moderngl
import pytest


@pytest.fixture(scope="session")
def gl_context() -> Iterator[moderngl.Context]:
    from rwarp.common.gl import GLError, create_context

    try:
        ctx = create_context()
    except GLError as error:
        pytest.skip(f"no EGL context: {error}")
    yield ctx
    ctx.release()


@pytest.fixture
def ctx(gl_context: moderngl.Context) -> Iterator[moderngl.Context]:
    """The session context, checked for GL errors before and after each test."""
    assert gl_context.error == "GL_NO_ERROR"
    yield gl_context
    assert gl_context.error == "GL_NO_ERROR"


# The container tests share this fixture (a stub answering /health).
from tests.docker_files import health_stub  # noqa: E402, F401
