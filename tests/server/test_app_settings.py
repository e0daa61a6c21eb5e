"""One settings object for the CLI, the environment and the tests; `rwarp serve` input errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from rwarp.cli import build_parser, main
from rwarp.common.cli import USER_ERROR_EXIT
from rwarp.server.settings import ServerSettings


def test_environment_variables_fill_settings_and_arguments_win(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("RWARP_MAX_SESSIONS", "3")
    monkeypatch.setenv("RWARP_SCENE_DIR", str(tmp_path))
    monkeypatch.setenv("RWARP_TOKEN", "s3cret")
    settings = ServerSettings()
    assert (settings.max_sessions, settings.scene_dir) == (3, tmp_path)
    assert settings.token_bytes() == b"s3cret" and "s3cret" not in repr(settings)
    assert ServerSettings(max_sessions=5).max_sessions == 5
    assert ServerSettings().host == "127.0.0.1"  # loopback unless asked otherwise


def test_serve_options_are_the_settings_fields(capsys: pytest.CaptureFixture[str]) -> None:
    args = build_parser().parse_args(["serve", "--port", "9000", "--token", "t"])
    assert (args.port, args.token) == ("9000", "t")
    assert not hasattr(args, "max_sessions"), "unset options leave the environment's value"
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    help_text = capsys.readouterr().out
    for option in ServerSettings.model_fields:
        assert "--" + option.replace("_", "-") in help_text
    assert "--max-sessions N" in help_text and "--scene-dir DIR" in help_text


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--port", "70000"], "--port"),
        (["--max-sessions", "0"], "--max-sessions"),
        (["--scene-dir", "/nonexistent/scenes"], "--scene-dir"),
        (["--token", ""], "--token"),
        (["--token", "secret\n"], "--token"),
        (["--max-pending", "0"], "--max-pending"),
        (["--send-timeout-s", "0"], "--send-timeout-s"),
        (["--log-level", "loud"], "--log-level"),
    ],
)
def test_bad_serve_settings_are_one_line_errors(
    argv: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["serve", *argv]) == USER_ERROR_EXIT
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and named in error, error
