"""The architecture, checked: agents/ never imports server/, no two product modules import each
other (directly or around a loop, lazily or not), loading a rig config needs no physics and no
pinocchio, and no two types share a name."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _modules() -> dict[str, Path]:
    out = {}
    for top in ("agents", "server"):
        for p in (ROOT / top).rglob("*.py"):
            parts = p.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imports(path: Path, known: dict[str, Path]) -> set[str]:
    """Every product module ``path`` imports, at any depth (lazy imports in functions too)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
        found.update(n for n in names if n in known)
    return found


def test_agents_never_import_server() -> None:
    mods = _modules()
    bad = {
        m: sorted(i for i in _imports(p, mods) if i.startswith("server"))
        for m, p in mods.items()
        if m.startswith("agents")
    }
    assert not {m: i for m, i in bad.items() if i}, "agents/ is the lower layer"


def test_no_import_cycles() -> None:
    mods = _modules()
    graph = {m: _imports(p, mods) - {m} for m, p in mods.items()}
    cycles = []
    for start in graph:  # a path back to start through its imports: a cycle
        stack: list[tuple[str, tuple[str, ...]]] = [(start, (start,))]
        seen: set[str] = set()
        while stack:
            node, path = stack.pop()
            for nxt in graph[node]:
                if nxt == start:
                    cycles.append(" -> ".join((*path, start)))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, (*path, nxt)))
    assert not cycles, "import cycles:\n" + "\n".join(sorted(set(cycles)))


def test_loading_a_rig_config_imports_no_physics_and_no_pinocchio() -> None:
    code = (
        "import sys; from agents.config import load_rig, shipped_config; "
        "[load_rig(shipped_config(r)) for r in ('koch', 'aloha', 'xm430_pair', 'openmanipulator_x')]; "
        "print(sorted(m for m in sys.modules if m == 'pinocchio' or m.startswith(('agents.sim.physics', "
        "'agents.sim.world', 'agents.sim.urdf_arm', 'agents.sim.single_link', 'agents.sim.emulator')) "
        "and m != 'agents.sim.world_config'))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_no_two_types_share_a_name() -> None:
    where: dict[str, list[str]] = {}
    for m, p in _modules().items():
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, ast.ClassDef):
                where.setdefault(node.name, []).append(m)
    assert not {n: ms for n, ms in where.items() if len(ms) > 1}
