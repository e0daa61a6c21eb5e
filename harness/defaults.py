"""What the harness asks the server for unless told: small images, so that the ground-truth
raytrace and the scoring of every display frame stay quick."""

from __future__ import annotations

from rwarp.common.session_params import SessionParams

HARNESS_SESSION = SessionParams.tool_defaults(width=320, height=180)
# The session options ``rwarp harness`` takes (its --scene also takes a file; smoothing is
# per method).
HARNESS_SESSION_OPTIONS = (
    "width",
    "height",
    "guard_band",
    "guard_budget",
    "codec",
    "quality",
    "density",
    "target_fps",
    "max_mbps",
)
