"""Static checks of ``docker/compose.yml`` and ``docker/nginx.conf`` (CI has no Docker
engine): services build from files that exist, run real ``rwarp`` commands, probe ``/health``
on the port they serve, and the balancer's upstreams match the services."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import yaml

from tests.docker_files import (
    COMPOSE_FILE,
    DOCKER,
    DOCKERFILES,
    FOREIGN_IMAGES,
    NGINX_CONF,
    REPO,
    _Health,
    check_probe_runs,
    check_serve_settings,
    image_command,
    parse_rwarp,
    probe_default_port,
    serve_port,
)

# --- compose ----------------------------------------------------------------------------


def compose() -> dict[str, Any]:
    data = yaml.safe_load(COMPOSE_FILE.read_text())
    assert isinstance(data, dict) and isinstance(data.get("services"), dict)
    return data


def services() -> dict[str, dict[str, Any]]:
    return dict(compose()["services"])


def built_images() -> dict[str, Path]:
    """Image name -> Dockerfile, for the services that build one."""
    images: dict[str, Path] = {}
    for service in services().values():
        if "build" in service:
            build = service["build"]
            context = (DOCKER / build["context"]).resolve()
            images[service["image"]] = context / build.get("dockerfile", "Dockerfile")
    return images


def service_dockerfile(name: str, service: dict[str, Any]) -> Path | None:
    if name in FOREIGN_IMAGES:
        assert str(service["image"]).startswith(FOREIGN_IMAGES[name])
        return None
    assert service.get("image") in built_images(), f"{name}: runs an image nobody builds"
    return built_images()[service["image"]]


def service_command(name: str, service: dict[str, Any]) -> list[str] | None:
    dockerfile = service_dockerfile(name, service)
    if dockerfile is None:
        return None
    command = service.get("command")
    if command is None:
        return image_command(dockerfile)
    assert isinstance(command, list), f"{name}: write command as a list (no shell parsing)"
    return [str(word) for word in command]


def environment(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    assert isinstance(env, dict), "environment as a mapping"
    return {str(k): str(v) for k, v in env.items()}


def rwarp_args(name: str) -> argparse.Namespace | None:
    service = services()[name]
    command = service_command(name, service)
    return None if command is None else parse_rwarp(command, f"compose service {name}")


def listen_port(name: str) -> int:
    """The container port service ``name`` accepts connections on."""
    if name == "balancer":
        ports = re.findall(r"^\s*listen\s+(\d+)\s*;", nginx_text(), re.MULTILINE)
        assert len(ports) == 1
        return int(ports[0])
    args = rwarp_args(name)
    assert args is not None and args.command == "serve", f"{name} is not a server"
    return serve_port(args, environment(services()[name]))


def profiles(service: dict[str, Any]) -> set[str]:
    return set(service.get("profiles", []))


def test_compose_builds_only_from_files_that_exist() -> None:
    for name, service in services().items():
        if "build" not in service:
            continue
        build = service["build"]
        context = (DOCKER / build["context"]).resolve()
        assert context.is_dir(), f"{name}: build context {context} is missing"
        dockerfile = context / build.get("dockerfile", "Dockerfile")
        assert dockerfile.is_file(), f"{name}: {dockerfile} is missing"
        assert dockerfile in DOCKERFILES, f"{name}: builds from outside docker/"
        if context == REPO:
            assert (REPO / ".dockerignore").is_file()


def test_compose_mounts_and_config_files_exist() -> None:
    data = compose()
    named = set(data.get("volumes") or {})
    for name, service in data["services"].items():
        for volume in service.get("volumes", []):
            if isinstance(volume, dict):
                kind, source = volume.get("type"), str(volume.get("source", ""))
            else:
                source = str(volume).split(":")[0]
                kind = "bind" if source.startswith((".", "/", "~")) else "volume"
            if kind == "bind":
                assert (DOCKER / source).exists(), f"{name}: mounts missing {source}"
            else:
                assert source in named, f"{name}: volume {source} is not declared"
        for env_file in service.get("env_file", []):
            path = env_file["path"] if isinstance(env_file, dict) else env_file
            assert (DOCKER / path).is_file(), f"{name}: env_file {path} is missing"
    for section in ("configs", "secrets"):
        for key, entry in (data.get(section) or {}).items():
            if "file" in entry:
                assert (DOCKER / entry["file"]).is_file(), f"{section}.{key}: missing file"


def test_compose_interpolation_is_well_formed() -> None:
    """Each `$` starts ${NAME}, ${NAME:-default}, ${NAME:?message} or $NAME, or is doubled."""
    lines = COMPOSE_FILE.read_text().splitlines()
    body = "\n".join(line for line in lines if not line.lstrip().startswith("#"))
    body = body.replace("$$", "")
    valid = re.compile(r"\$(\{[A-Za-z_][A-Za-z0-9_]*(:?[-?+][^${}]*)?\}|[A-Za-z_])")
    for match in re.finditer(r"\$", body):
        rest = body[match.start() :]
        assert valid.match(rest), f"bad interpolation near {rest[:40]!r}"


def test_every_compose_service_runs_a_valid_rwarp_command() -> None:
    checked = 0
    for name in services():
        args = rwarp_args(name)
        if args is None:
            continue
        checked += 1
        if args.command == "serve":
            check_serve_settings(args)
            assert args.host == "0.0.0.0"
    assert checked >= 4


def test_compose_servers_take_the_token_from_the_environment() -> None:
    for name, service in services().items():
        if name in FOREIGN_IMAGES:
            continue
        token = environment(service).get("RWARP_TOKEN", "")
        assert token.startswith("${RWARP_TOKEN:?"), f"{name}: RWARP_TOKEN must be required"


def test_compose_server_healthchecks_probe_health_on_the_served_port(
    health_stub: tuple[int, type[_Health]],
) -> None:
    servers = [n for n in services() if (a := rwarp_args(n)) is not None and a.command == "serve"]
    assert {"server", "render-1"} <= set(servers)
    probes = set()
    for name in servers:
        test = services()[name]["healthcheck"]["test"]
        assert test[0] == "CMD", f"{name}: exec form"
        command = [str(word) for word in test[1:]]
        assert "/health" in command[-1]
        assert probe_default_port(command[-1]) == listen_port(name), name
        probes.add(tuple(command))
    for command in probes:
        check_probe_runs(list(command), health_stub)


def test_compose_dependencies_wait_for_healthy_services() -> None:
    all_services = services()
    for name, service in all_services.items():
        depends = service.get("depends_on", {})
        assert isinstance(depends, dict), f"{name}: depends_on with conditions"
        for target, rule in depends.items():
            assert target in all_services, f"{name} depends on unknown {target}"
            assert rule.get("condition") == "service_healthy", f"{name} -> {target}"
            check = all_services[target].get("healthcheck", {})
            assert check and not check.get("disable"), f"{target} has no health check"
            assert profiles(all_services[target]) <= profiles(service) or not profiles(
                all_services[target]
            ), f"{name} depends on {target} from another profile"


def test_compose_clients_connect_to_a_service_and_port_that_exist() -> None:
    clients = 0
    all_services = services()
    for name, service in all_services.items():
        args = rwarp_args(name)
        if args is None or args.command != "view":
            continue
        clients += 1
        assert args.headless and args.out is not None, f"{name}: headless, with --out"
        url = urlsplit(args.server)
        assert url.scheme == "ws" and url.path == "/ws", f"{name}: {args.server}"
        assert url.hostname in all_services, f"{name}: no service {url.hostname}"
        assert url.port == listen_port(url.hostname), f"{name}: wrong port in {args.server}"
        assert url.hostname in service.get("depends_on", {}), f"{name} must wait for it"
        assert str(args.out).startswith("/home/rwarp/out")
        assert any(str(v).endswith(":/home/rwarp/out") for v in service.get("volumes", []))
    assert clients >= 2


def test_compose_published_ports_reach_the_listening_port() -> None:
    for name, service in services().items():
        for mapping in service.get("ports", []):
            container = int(str(mapping).rsplit(":", 1)[1].split("/")[0])
            assert container == listen_port(name), f"{name}: {mapping}"


def test_compose_has_single_and_scaled_setups() -> None:
    all_services = services()
    assert not profiles(all_services["server"]) and not profiles(all_services["harness"])
    scaled = {n for n, s in all_services.items() if "scaled" in profiles(s)}
    assert "balancer" in scaled
    assert len([n for n in scaled if n.startswith("render-")]) >= 2


# --- nginx ------------------------------------------------------------------------------


def nginx_text() -> str:
    lines = NGINX_CONF.read_text().splitlines()
    return "\n".join(re.sub(r"(^|\s)#.*$", "", line) for line in lines)


def nginx_block(text: str, header: str) -> str:
    """The body of the first ``header { ... }`` block (braces balanced)."""
    match = re.search(re.escape(header) + r"\s*\{", text)
    assert match is not None, f"nginx.conf has no `{header}` block"
    depth, index = 1, match.end()
    while depth:
        depth += {"{": 1, "}": -1}.get(text[index], 0)
        index += 1
    return text[match.end() : index - 1]


def test_nginx_upstream_is_exactly_the_scaled_render_services() -> None:
    text = nginx_text()
    upstreams = re.findall(r"upstream\s+(\S+)\s*\{", text)
    assert len(upstreams) == 1
    body = nginx_block(text, f"upstream {upstreams[0]}")
    targets = re.findall(r"^\s*server\s+([\w.-]+):(\d+)", body, re.MULTILINE)
    all_services = services()
    renderers = {
        n
        for n, s in all_services.items()
        if "scaled" in profiles(s) and (a := rwarp_args(n)) is not None and a.command == "serve"
    }
    assert {host for host, _ in targets} == renderers
    for host, port in targets:
        assert int(port) == listen_port(host), f"{host}:{port}"
    assert set(all_services["balancer"]["depends_on"]) == renderers
    assert re.search(r"^\s*(ip_hash|hash\s+\S+\s+consistent)\s*;", body, re.MULTILINE), (
        "sticky sessions need ip_hash or a consistent hash"
    )
    for target in re.findall(r"proxy_pass\s+http://([^/;\s]+)", text):
        assert target in upstreams


def nginx_seconds(block: str, directive: str) -> float:
    match = re.search(directive + r"\s+(\d+)(ms|s|m|h)?\s*;", block)
    assert match is not None, f"{directive} missing"
    unit = {"ms": 1e-3, "s": 1, "m": 60, "h": 3600, None: 1}[match.group(2)]
    return int(match.group(1)) * unit


def test_nginx_passes_websockets_and_tells_a_gone_server_in_seconds() -> None:
    """A handshake that a server does not answer (a hung one completes connections and says
    nothing) or a connect it does not take is given up within seconds, moves to the next
    server and leaves the failed one out for a while; a live server's idle session is never
    silent that long (it pings every websocket more often than the read timeout)."""
    from rwarp.server.daemon import WS_PING_INTERVAL_S

    ws = nginx_block(nginx_text(), "location = /ws")
    assert re.search(r"proxy_http_version\s+1\.1\s*;", ws)
    assert re.search(r"proxy_set_header\s+Upgrade\s+\$http_upgrade\s*;", ws)
    connection = re.search(r"proxy_set_header\s+Connection\s+(\S+)\s*;", ws)
    assert connection is not None
    if connection.group(1).startswith("$"):
        name = connection.group(1)[1:]
        assert re.search(r"map\s+\$http_upgrade\s+\$" + name + r"\s*\{", nginx_text())
    else:
        assert connection.group(1).strip('"') == "upgrade"
    read_s = nginx_seconds(ws, "proxy_read_timeout")
    assert 2 * WS_PING_INTERVAL_S <= read_s <= 3.0, "above two pings, below the failover bound"
    assert nginx_seconds(ws, "proxy_connect_timeout") <= 2.0
    assert nginx_seconds(ws, "proxy_send_timeout") >= 600, "a slow client's session lives on"
    next_upstream = re.search(r"proxy_next_upstream\s+([^;]+);", ws)
    assert next_upstream is not None and {"error", "timeout"} <= set(next_upstream.group(1).split())
    upstream = nginx_block(nginx_text(), "upstream rwarp_render")
    for line in re.findall(r"^\s*server\s+[^;]+;", upstream, re.MULTILINE):
        fails = re.search(r"max_fails=(\d+)", line)
        assert fails is not None and int(fails.group(1)) == 1, line


def test_nginx_upstreams_script_writes_the_conf_for_n_servers(tmp_path: Path) -> None:
    script = REPO / "docker" / "nginx_upstreams.py"

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, str(script), *args], capture_output=True, text=True, check=False
        )

    shipped = NGINX_CONF.read_text()
    assert run("3").stdout == shipped  # the shipped file is the script's for 3 servers
    two = run("2").stdout
    assert re.findall(r"server (render-\d+):8765 max_fails=1 fail_timeout=10s;", two) == [
        "render-1",
        "render-2",
    ]
    assert two.replace("render-2", "render-3") != shipped  # a line went, not only a name
    assert len(two.splitlines()) == len(shipped.splitlines()) - 1
    refused = run("0")
    assert refused.returncode == 2 and "servers must be 1 or more, got 0" in refused.stderr
    broken = tmp_path / "nginx.conf"
    broken.write_text("events {}\n")
    missing = run("2", "--conf", str(broken))
    assert missing.returncode == 2 and "expected one run of" in missing.stderr


def test_compose_balancer_uses_this_nginx_conf() -> None:
    volumes = services()["balancer"]["volumes"]
    assert "./nginx.conf:/etc/nginx/nginx.conf:ro" in volumes


# --- docs -------------------------------------------------------------------------------


def test_rwarp_variables_named_in_docs_and_compose_exist() -> None:
    """Each RWARP_* is a server setting (env RWARP_<FIELD>) or a variable compose reads."""
    from rwarp.server.settings import ServerSettings

    settings = {f"RWARP_{name.upper()}" for name in ServerSettings.model_fields}
    compose_text = COMPOSE_FILE.read_text()
    compose_vars = set(re.findall(r"\$\{(RWARP_[A-Z0-9_]+)", compose_text))
    for path in (REPO / "docs" / "deploy.md", COMPOSE_FILE, *DOCKERFILES):
        for name in set(re.findall(r"\bRWARP_[A-Z0-9_]+", path.read_text())):
            assert name in settings | compose_vars, f"{path.name} names unknown {name}"


def test_deploy_doc_names_only_existing_files() -> None:
    text = (REPO / "docs" / "deploy.md").read_text()
    for path in set(re.findall(r"\b((?:docker|docs)/[\w.-]+\.[\w]+)", text)):
        assert (REPO / path).is_file(), f"docs/deploy.md names missing {path}"
    for dockerfile in DOCKERFILES:
        assert f"docker/{dockerfile.name}" in text
