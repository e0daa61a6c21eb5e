"""What the harness library raises when it cannot run as asked.

``HarnessError.setting`` names the ``HarnessSettings`` field at fault (None when no one
setting is), and its text reads on from that name: library callers see ``scene: ...``, and
``rwarp harness`` shows the option, ``--scene: ...``. The command line's own wording lives
with the command line (``rwarp.harness.command``), not here.
"""

from __future__ import annotations


class HarnessError(ValueError):
    def __init__(self, setting: str | None, text: str) -> None:
        super().__init__(text if setting is None else f"{setting}{text}")
        self.setting = setting
        self.text = text

    def option_text(self) -> str:
        """The message with the setting written as its command-line option."""
        if self.setting is None:
            return self.text
        return f"--{self.setting.replace('_', '-')}{self.text}"
