"""Cases of ``bench/soak.py`` on bad input and what the logs show: a camera far away,
messages ``docs/protocol.md`` says are refused, broken scene files, and the token."""

from __future__ import annotations

import asyncio
import base64
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.soak_clients import Peer, PeerClosedError
from bench.soak_context import (
    Context,
    Outcome,
    attempt_session,
    case,
    one_line,
    session_frame,
)
from bench.soak_messages import Msg, array_map, camera_bytes, orbit_view, pack, welcome_bytes
from bench.soak_server import TOKEN, ServerSpec, http_json

SCENE_JSON = """{"camera": {"eye": [0, 2, 6], "target": [0, 1, 0], "fov_y_deg": 60},
 "objects": [{"type": "sphere", "center": [0, 1, 0], "radius": 1,
              "material": {"albedo": [0.8, 0.3, 0.2], "reflectivity": 0.5}}]}"""


@case(
    "far_camera",
    load=lambda p: "one CameraUpdate whose view translates by (1e6, -1e6, 1e6)",
    target="ErrorMessage/close 1007 naming the field; no 1011, no traceback",
    limit_s=lambda p: 60,
)
async def far_camera(ctx: Context) -> Outcome:
    server = await ctx.server()
    peer = await ctx.peer(server)
    await peer.hello()
    view = np.eye(4)
    view[:3, 3] = (1e6, -1e6, 1e6)
    await peer.send(camera_bytes(0, 0.0, view=array_map(view)))
    frames, closed = await peer.collect(3.0)
    await asyncio.sleep(0.3)
    codes = [code for code, _ in peer.errors] + ([closed.code] if closed else [])
    named = any(code == 1007 and "view" in text for code, text in peer.errors) or bool(
        closed and closed.code == 1007 and "view" in closed.reason
    )
    tracebacks = ctx.tracebacks(server)
    figure = (
        f"errors {[f'{c} {one_line(t, 120)}' for c, t in peer.errors]}; "
        f"close: {closed.label if closed else 'none (session open)'}; frames: {frames}; "
        f"tracebacks: {tracebacks}"
    )
    passed = named and 1011 not in codes and tracebacks == 0
    return Outcome(figure, passed, {"codes": codes, "frames": frames, "tracebacks": tracebacks})


async def _settings_string(ctx: Context, peer: Peer) -> tuple[str, bool]:
    await peer.send(pack({"type": Msg.SETTINGS, "width": "160"}))
    _, closed = await peer.collect(1.5)
    got = f"errors {[c for c, _ in peer.errors]}"
    if closed is not None:
        return f"{got}, then close {closed.label}", False
    await peer.send(camera_bytes(1, 0.1))
    try:
        await peer.until(Msg.FRAME, 10.0)
    except (PeerClosedError, TimeoutError) as error:
        return f"{got}, then no frame ({one_line(error, 60)})", False
    return f"{got}, then a frame", any(code == 1007 for code, _ in peer.errors)


async def _client_welcome(ctx: Context, peer: Peer) -> tuple[str, bool]:
    await peer.send(welcome_bytes(peer.version))
    closed = await peer.until_closed(3.0)
    return f"close {closed.label}", closed.code == 1002


async def _float_shape(ctx: Context, peer: Peer) -> tuple[str, bool]:
    view = array_map(orbit_view(0.0), shape=[4.0, 4.0])
    await peer.send(camera_bytes(0, 0.0, view=view))
    frames, closed = await peer.collect(3.0)
    if closed is None:
        return f"accepted ({frames} frame(s), session open)", False
    return f"close {closed.label}", closed.code == 1007


async def _bad_utf8(ctx: Context, peer: Peer) -> tuple[str, bool]:
    server = ctx.servers[-1]
    before = ctx.tracebacks(server)
    await peer.send(b"\xff\xfe\xfd", text=True)
    closed = await peer.until_closed(3.0)
    await asyncio.sleep(0.3)
    tracebacks = ctx.tracebacks(server) - before
    passed = closed.code == 1007 and not tracebacks
    return f"close {closed.label}, {tracebacks} traceback(s)", passed


@case(
    "docs_vs_behaviour",
    load=lambda p: (
        '4 sessions: SessionSettings width "160"; a client WELCOME; view shape '
        "[4.0, 4.0]; a text frame of invalid UTF-8"
    ),
    target="1007 ErrorMessage and the session goes on; close 1002; close 1007; close 1007 "
    "without traceback",
    limit_s=lambda p: 90,
)
async def docs_vs_behaviour(ctx: Context) -> Outcome:
    server = await ctx.server()
    checks = {
        "settings width str": _settings_string,
        "client WELCOME": _client_welcome,
        "float shape": _float_shape,
        "invalid UTF-8 text": _bad_utf8,
    }
    observed: dict[str, str] = {}
    passed: dict[str, bool] = {}
    for name, check in checks.items():
        outcome, peer = await attempt_session(ctx, server)
        if peer is None:
            observed[name], passed[name] = f"HELLO: {outcome}", False
            continue
        try:
            observed[name], passed[name] = await check(ctx, peer)
        except (PeerClosedError, TimeoutError) as error:
            observed[name], passed[name] = f"{type(error).__name__} {one_line(error, 80)}", False
        peer.abort()
    figure = "; ".join(f"{n}: {observed[n]} [{'ok' if passed[n] else 'no'}]" for n in checks)
    return Outcome(figure, all(passed.values()), {"observed": observed, "passed": passed})


def _scene_error(listing: Any, name: str) -> str | None:
    """The error GET /scenes gives for scene ``name``, in whatever shape it has."""
    if isinstance(listing, dict):
        if isinstance(listing.get(name), str):
            return str(listing[name])
        if listing.get("name") == name:
            for key, value in listing.items():
                if "error" in key and isinstance(value, str):
                    return value
        values: list[Any] = list(listing.values())
    elif isinstance(listing, list):
        values = listing
    else:
        return None
    for value in values:
        if isinstance(value, str) and name in value and value != name:
            return value
        found = _scene_error(value, name) if isinstance(value, dict | list) else None
        if found:
            return found
    return None


@case(
    "scene_cache",
    load=lambda p: (
        "--scene-dir with a good scene and a broken file; 5 HELLOs for the broken "
        "one; the good one corrupted while in use"
    ),
    target="/scenes gives the broken file's one-line error; its HELLO refused 1007 within 1 s; "
    "the corrupted scene still served or refused with a one-line reason; 0 tracebacks",
    limit_s=lambda p: 180,
)
async def scene_cache(ctx: Context) -> Outcome:
    folder = Path(tempfile.mkdtemp(prefix="soak-scenes-"))
    ctx.on_exit(shutil.rmtree, folder, True)
    (folder / "ball.json").write_text(SCENE_JSON)
    (folder / "damaged.json").write_text("{garbage")
    server = await ctx.server(ServerSpec(scene_dir=str(folder)), fresh=True)
    server.dirty = True
    status, listing = await asyncio.to_thread(http_json, server.port, "/scenes")
    reported = _scene_error(listing, "damaged")
    refusals: list[tuple[float, str]] = []
    for _ in range(5):
        start = time.monotonic()
        outcome, peer = await attempt_session(ctx, server, timeout=10.0, scene="damaged")
        refusals.append((time.monotonic() - start, outcome))
        if peer is not None:
            await peer.close()
    before = await session_frame(ctx, server, "ball", timeout=60.0)
    (folder / "ball.json").write_text('{"camera": garbage \x00')
    after = await session_frame(ctx, server, "ball", timeout=30.0)
    await asyncio.sleep(0.5)
    tracebacks = ctx.tracebacks(server)
    first_s, first = refusals[0]
    refused_ok = first_s <= 1.0 and "1007" in first
    after_ok = after == "frame" or ("closed" in after and "ball" in after and "\n" not in after)
    reported_ok = bool(reported) and "\n" not in str(reported)
    figure = (
        f"/scenes: {one_line(reported, 100) if reported else f'no error for it ({status})'}; "
        f"HELLO damaged: {first} in {first_s:.2f} s (5 tries, slowest "
        f"{max(t for t, _ in refusals):.2f} s); ball: {before} before, {after} after the "
        f"corruption; tracebacks: {tracebacks}"
    )
    details = {"scenes": listing, "refusals": refusals, "before": before, "after": after}
    passed = reported_ok and refused_ok and before == "frame" and after_ok and tracebacks == 0
    return Outcome(figure, passed, details | {"tracebacks": tracebacks})


def _secret_forms(secret: str) -> dict[str, str]:
    raw = secret.encode()
    return {
        "text": secret,
        "hex": raw.hex(),
        "HEX": raw.hex().upper(),
        "spaced hex": raw.hex(" "),
        "base64": base64.b64encode(raw).decode(),
        "bytes repr": repr(raw)[2:-1],
    }


@case(
    "token_in_logs",
    load=lambda p: (
        "servers at --log-level debug and trace: token as msgpack bytes, a wrong "
        "token, the token in the URL query, a good session"
    ),
    target="the token in no log line (as text, hex or base64)",
    limit_s=lambda p: 180,
)
async def token_in_logs(ctx: Context) -> Outcome:
    wrong = "wrong-" + TOKEN[::-1]
    forms = _secret_forms(TOKEN)
    hits: dict[str, list[str]] = {}
    outcomes: dict[str, dict[str, str]] = {}
    wrong_logged = 0
    for level in ("debug", "trace"):
        server = await ctx.server(ServerSpec(log_level=level), fresh=True)
        tries: dict[str, dict[str, Any]] = {
            "token as bytes": {"token": TOKEN.encode()},
            "wrong token": {"token": wrong},
            "token in URL only": {"query": f"?token={TOKEN}", "token": None},
        }
        outcomes[level] = {}
        for name, fields in tries.items():
            outcomes[level][name], peer = await attempt_session(ctx, server, **fields)
            if peer is not None:
                await peer.close()
        outcomes[level]["good session"] = await session_frame(ctx, server, "thesis", 60.0)
        await asyncio.sleep(0.5)
        log = ctx.log(server)
        wrong_logged += log.count(wrong)
        hits[level] = []
        for line in log.splitlines():
            found = [form for form, text in forms.items() if text in line]
            for text in forms.values():
                line = line.replace(text, "<TOKEN>")
            if found:
                hits[level].append(f"{'/'.join(found)}: {one_line(line, 200)}")
    total = sum(len(lines) for lines in hits.values())
    figure = (
        f"lines with the token: debug {len(hits['debug'])}, trace {len(hits['trace'])}"
        + (f" (first: {hits['debug'][0] if hits['debug'] else hits['trace'][0]})" if total else "")
        + f"; wrong token logged {wrong_logged}x"
    )
    return Outcome(figure, total == 0, {"hits": hits, "outcomes": outcomes})
