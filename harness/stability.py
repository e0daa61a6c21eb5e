"""The stability suite (``rwarp harness --suite stability``): named cases where warping is known
to fail or degrade, each run through the deterministic harness and checked (``docs/stability.md``).

A ``Case`` is a scene, a camera path, a network, methods and a size; ``check`` turns the run's
``frames.csv`` into the case's key numbers and the pass/fail of its expectation. ``run_suite``
runs the cases on one server and one GL context and writes one run dir per case (with its
``report.html``), ``stability.json`` and ``stability.html``.
"""

from __future__ import annotations

import html
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import moderngl

from rwarp.client.camera_path import record, save_path
from rwarp.common.json_files import write_json
from rwarp.harness.run import run_harness
from rwarp.harness.stability_cases import CASE_NAMES, CASES, Case, case_named
from rwarp.harness.stability_checks import read_rows

__all__ = ["CASES", "CASE_NAMES", "Case", "case_named", "run_case", "run_suite", "write_index"]


def run_case(
    case: Case,
    out: Path,
    *,
    quick: bool = False,
    server: str | None = None,
    ctx: moderngl.Context | None = None,
    flip: bool = False,
    report: bool = True,
) -> dict[str, Any]:
    """Run one case into ``out`` (its run dir); returns its ``stability.json`` entry."""
    out.mkdir(parents=True, exist_ok=True)
    settings = case.settings(quick, server, flip, "orbit")
    path = case.path
    if not isinstance(path, str):
        file = out / "camera_path.json"
        save_path(file, record(path(settings.start_camera()), settings.frames, settings.display_hz))
        path = str(file)
    settings = case.settings(quick, server, flip, path)
    summary = run_harness(settings, case.profile(quick), out, ctx)
    numbers, passed = case.checker(quick)(read_rows(out))
    if report:
        from rwarp.harness.report import write_report

        write_report(out)
    return {
        "name": case.name,
        "hard": case.hard,
        "expectation": case.expectation,
        "passed": bool(passed),
        "numbers": {k: round(v, 4) if math.isfinite(v) else None for k, v in numbers.items()},
        "run_dir": out.name,
        "settings": {**summary["settings"], "path": Path(path).name},
        "network": summary["network"],
    }


def run_suite(
    out: Path,
    *,
    quick: bool = False,
    names: Sequence[str] = CASE_NAMES,
    server: str | None = None,
    ctx: moderngl.Context | None = None,
    flip: bool = False,
    report: bool = True,
) -> dict[str, Any]:
    """Run the named cases into ``out/<case>/``; writes ``stability.json`` and ``.html``."""
    from rwarp.common.cli import make_out_dir, user_gl_context
    from rwarp.harness.server import LocalServer

    make_out_dir(out)
    context = user_gl_context() if ctx is None else ctx
    local = LocalServer().__enter__() if server is None else None
    url = local.url if local is not None else server
    try:
        options: dict[str, Any] = {"quick": quick, "server": url, "ctx": context, "flip": flip}
        entries = [run_case(case_named(n), out / n, report=report, **options) for n in names]
    finally:
        if local is not None:
            local.__exit__(None, None, None)
        if ctx is None:
            context.release()
    document = {"suite": "stability", "quick": quick, "cases": entries}
    write_json(out / "stability.json", document)
    write_index(document, out, report)
    for entry in entries:
        verdict = "pass" if entry["passed"] else "FAIL"
        print(f"stability: {entry['name']}: {verdict} {entry['numbers']}", file=sys.stderr)
    return document


def write_index(document: dict[str, Any], out: Path, linked: bool = True) -> Path:
    """``stability.html``: each case, its expectation, numbers, verdict and report."""
    esc = html.escape
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>rwarp stability suite</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
        "td,th{border:1px solid #ccc;padding:3px 6px}table{border-collapse:collapse}"
        ".pass{color:#070}.fail{color:#b00;font-weight:bold}"
        "iframe{width:100%;height:420px;border:1px solid #ccc}</style></head><body>",
        f"<h1>rwarp stability suite{' (quick)' if document['quick'] else ''}</h1><table>",
        "<tr><th>case</th><th>expectation</th><th>result</th><th>numbers</th></tr>",
    ]
    for entry in document["cases"]:
        verdict = "pass" if entry["passed"] else "fail"
        numbers = "<br>".join(f"{esc(k)} = {v}" for k, v in entry["numbers"].items())
        parts.append(
            f"<tr><td><a href='#{esc(entry['name'])}'>{esc(entry['name'])}</a></td>"
            f"<td>{esc(entry['expectation'])}</td><td class='{verdict}'>{verdict}</td>"
            f"<td>{numbers}</td></tr>"
        )
    parts.append("</table>")
    for entry in document["cases"]:
        report = f"{entry['run_dir']}/report.html"
        parts.append(f"<h2 id='{esc(entry['name'])}'>{esc(entry['name'])}</h2>")
        parts.append(f"<p>{esc(entry['hard'])}.</p>")
        if linked:
            parts.append(f"<p><a href='{esc(report)}'>{esc(report)}</a></p>")
            parts.append(f"<iframe src='{esc(report)}' loading='lazy'></iframe>")
    parts.append("</body></html>")
    path = out / "stability.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
