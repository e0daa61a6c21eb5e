"""The package's floors, read from the source: every ``import`` of every module (at the top,
inside functions, under ``TYPE_CHECKING``) is an edge of the import graph, which must have
no cycle; ``common`` imports nothing of the others, ``server`` and ``client`` never import
each other, and only the harness and the command stand on both."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"rwarp": "rwarp", "common": "rwarp.common", "server": "rwarp.server"}
PACKAGES |= {"client": "rwarp.client", "harness": "rwarp.harness"}


def module_files() -> dict[str, Path]:
    modules = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).glob("*.py")):
            name = package if path.stem == "__init__" else f"{package}.{path.stem}"
            modules[name] = path
    return modules


def import_graph() -> dict[str, set[str]]:
    modules = module_files()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.stem == "__init__" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(
                        [*package.split(".")[: len(package.split(".")) - node.level + 1], base]
                    ).strip(".")
                targets = [f"{base}.{alias.name}" for alias in node.names] + [base]
            for target in targets:
                # the longest module name the import names (``from a import b`` may be either)
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name and target.startswith("rwarp"):
                    graph[name].add(target)
    return graph


def floor(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in PACKAGES else "rwarp"


def test_the_import_graph_has_no_cycle() -> None:
    graph = import_graph()
    assert len(graph) > 80 and sum(map(len, graph.values())) > 200  # it read the package
    done: set[str] = set()
    path: list[str] = []

    def visit(module: str) -> None:
        if module in path:
            raise AssertionError(
                "import cycle: " + " -> ".join([*path[path.index(module) :], module])
            )
        if module in done:
            return
        path.append(module)
        for target in sorted(graph[module]):
            visit(target)
        path.pop()
        done.add(module)

    for module in sorted(graph):
        visit(module)


def test_each_floor_imports_only_the_floors_below() -> None:
    allowed = {
        "common": {"common"},
        "server": {"common", "server"},
        "client": {"common", "client"},
        "harness": {"common", "server", "client", "harness"},
        "rwarp": {"common", "server", "client", "harness", "rwarp"},
    }
    wrong = [
        f"{module} imports {target}"
        for module, targets in import_graph().items()
        for target in sorted(targets)
        if floor(target) not in allowed[floor(module)]
    ]
    assert wrong == []


def test_the_protocol_does_not_import_argparse() -> None:
    # The wire protocol is for every client, command line or not.
    import subprocess
    import sys

    code = "import sys, rwarp.common.protocol; print('argparse' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.stdout.strip() == "False", result.stderr


def test_every_rwarp_import_is_a_path_on_disk() -> None:
    # `from rwarp.server.session import ...` names rwarp/server/session.py, in a checkout as
    # installed: the floors are committed links in rwarp/, not an import hook's mapping.
    for floor in ("common", "server", "client", "harness"):
        link = ROOT / "rwarp" / floor
        assert link.is_symlink() and link.readlink() == Path("..") / floor, floor
    named: set[str] = set()
    for folder in ("rwarp", "common", "server", "client", "harness", "tests", "bench"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    named.add(node.module)
                elif isinstance(node, ast.Import):
                    named.update(alias.name for alias in node.names)
    modules = {name for name in named if name == "rwarp" or name.startswith("rwarp.")}
    assert "rwarp.server.session" in modules
    for name in modules:
        path = ROOT.joinpath(*name.split("."))
        assert path.with_suffix(".py").is_file() or (path / "__init__.py").is_file(), name
