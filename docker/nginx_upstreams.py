"""Print docker/nginx.conf for N render servers: its upstream lists render-1 ... render-N.

    python3 docker/nginx_upstreams.py 5 > /tmp/nginx.conf && mv /tmp/nginx.conf docker/nginx.conf

nginx refuses to start when a name in the upstream does not resolve, so the list must be
exactly the render services that run (compose's render-K; add or remove those too). Only
the upstream's `server render-K:...` lines change; each keeps the first one's parameters.
Standard library only: it runs on any host with Python 3, outside rwarp's environment.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

CONF = Path(__file__).resolve().with_name("nginx.conf")
SERVER_LINE = re.compile(r"^(?P<indent>\s*)server\s+render-\d+(?P<rest>:\S+.*;)\s*$")


def upstreams_for(text: str, count: int) -> str:
    """``text`` (an nginx.conf) with its render-K server lines replaced by ``count`` lines."""
    lines = text.splitlines(keepends=True)
    found = [i for i, line in enumerate(lines) if SERVER_LINE.match(line)]
    if not found or found != list(range(found[0], found[-1] + 1)):
        raise ValueError("nginx.conf: expected one run of `server render-K:PORT ...;` lines")
    first = SERVER_LINE.match(lines[found[0]])
    assert first is not None
    indent, rest = first.group("indent"), first.group("rest")
    servers = [f"{indent}server render-{k}{rest}\n" for k in range(1, count + 1)]
    return "".join(lines[: found[0]] + servers + lines[found[-1] + 1 :])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("servers", type=int, help="how many render servers (1 or more)")
    parser.add_argument("--conf", type=Path, default=CONF, help="the file to start from")
    args = parser.parse_args(argv)
    if args.servers < 1:
        parser.error(f"servers must be 1 or more, got {args.servers}")
    try:
        sys.stdout.write(upstreams_for(args.conf.read_text(), args.servers))
    except (OSError, ValueError) as error:
        parser.error(str(error))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
