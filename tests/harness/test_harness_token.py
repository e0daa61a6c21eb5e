"""The harness against the user's ``--server`` when that server wants a token: taken from
``$RWARP_TOKEN`` as ``rwarp view`` takes it, and never written to the outputs."""

from __future__ import annotations

from pathlib import Path

import moderngl
import pytest

from rwarp.cli import main
from tests.servers import ServerUnderTest

TOKEN = "harness-token-5c1e"
ARGS = ["harness", "--width", "48", "--height", "27", "--seconds", "0.1", "--no-report"]


def run(url: str, out: Path, gl_context: moderngl.Context) -> int:
    try:
        return main([*ARGS, "--methods", "stale", "--server", url, "--out", str(out)])
    finally:  # the command made (and released) its own context current: restore the tests'
        gl_context.__enter__()  # type: ignore[no-untyped-call]


def test_the_harness_takes_a_servers_token_from_the_environment(
    gl_context: moderngl.Context,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    with ServerUnderTest(token=TOKEN) as server:
        monkeypatch.delenv("RWARP_TOKEN", raising=False)
        assert run(server.url, tmp_path / "without", gl_context) == 2
        error = capsys.readouterr().err.strip()
        assert error == "rwarp harness: error: --server: server error 1008: missing token"
        monkeypatch.setenv("RWARP_TOKEN", TOKEN)
        assert run(server.url, tmp_path / "with", gl_context) == 0
    written = [p for p in (tmp_path / "with").rglob("*") if p.is_file()]
    assert (tmp_path / "with" / "summary.json") in written
    for path in written:
        assert TOKEN.encode() not in path.read_bytes(), path.name


def test_the_harness_runs_its_own_server_whatever_rwarp_token_says(
    gl_context: moderngl.Context, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With ``RWARP_TOKEN`` exported (for ``rwarp view``, say), the server the harness starts
    for itself must not ask for it: its HELLO carries none."""
    monkeypatch.setenv("RWARP_TOKEN", TOKEN)
    try:
        code = main([*ARGS, "--methods", "stale", "--out", str(tmp_path / "own")])
    finally:
        gl_context.__enter__()  # type: ignore[no-untyped-call]
    assert code == 0
    assert (tmp_path / "own" / "summary.json").is_file()
