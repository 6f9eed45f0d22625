"""The folder rules of docs/architecture.md, checked on the source itself.

- zenoh is imported only by the transport (`schemas/transport/`), the bus shells
  (`consumers/services/`, the sim worker, the mission driver) and `ops/`;
- the pure contract (`schemas/` without `transport/`) imports without zenoh installed;
- folders import each other one way: no cycle between schemas, storage, producers,
  consumers and ops, and `schemas` imports no other folder.
"""

from __future__ import annotations

import pytest

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("schemas", "storage", "producers", "consumers", "ops")
ZENOH_ALLOWED = ("schemas/transport/", "consumers/services/", "producers/worker.py", "producers/mission.py", "ops/")


def _sources():
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), ast.parse(path.read_text(), filename=str(path))


def _imports(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module
            yield from (f"{node.module}.{a.name}" for a in node.names)


def test_zenoh_is_imported_only_by_transport_services_and_ops():
    offenders = sorted(rel for rel, tree in _sources() if not rel.startswith(ZENOH_ALLOWED)
                       and any(m == "zenoh" or m.startswith("zenoh.") for m in _imports(tree)))
    assert offenders == []


@pytest.mark.integration  # a fresh interpreter without zenoh
def test_pure_contract_imports_without_zenoh(tmp_path):
    # A meta-path finder that refuses zenoh stands in for "zenoh not installed".
    code = (
        "import sys, importlib, pkgutil\n"
        "class NoZenoh:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'zenoh' or name.startswith('zenoh.'):\n"
        "            raise ImportError('zenoh is not installed')\n"
        "sys.meta_path.insert(0, NoZenoh())\n"
        "import imrisk.schemas as s\n"
        "for m in pkgutil.iter_modules(s.__path__, 'imrisk.schemas.'):\n"
        "    if m.name != 'imrisk.schemas.transport':\n"
        "        importlib.import_module(m.name)\n"
        "import imrisk.consumers.core.predictor, imrisk.storage, imrisk.consumers.analysis.report\n"
        "assert 'zenoh' not in sys.modules\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def _folder_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {f: set() for f in FOLDERS}
    for rel, tree in _sources():
        here = rel.split("/")[0]
        for m in _imports(tree):
            parts = m.split(".")
            if parts[0] == "imrisk" and len(parts) > 1 and parts[1] in FOLDERS and parts[1] != here:
                graph[here].add(parts[1])
    return graph


def test_no_import_cycle_between_folders():
    graph = _folder_graph()
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node: str, path: list[str]) -> bool:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle.extend(path + [node, nxt])
                return True
            if nxt not in state and visit(nxt, path + [node]):
                return True
        state[node] = 2
        return False

    assert not any(visit(f, []) for f in FOLDERS if f not in state), f"import cycle: {' -> '.join(cycle)}"
    assert graph["schemas"] == set(), "the contract imports no other folder"
    assert graph["storage"] <= {"schemas"}
