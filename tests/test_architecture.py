"""docs/ARCHITECTURE.md's import rules, checked on the source: imports point down the layers only."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "cosim"

#: top-level part of cosim -> layer (docs/ARCHITECTURE.md's table); a part may import its own layer or below
LAYERS = {
    "__init__": 0, "config": 0, "errors": 0,
    "world": 1, "radio": 1, "uav": 1, "traffic": 1,
    "scenarios": 2,
    "envs": 3,
    "fmeac": 4,
    "mavlink": 5, "record": 5, "loop": 5,
    "cli": 6, "__main__": 6,
}
#: pairs of the same layer that must not import each other (importer, imported)
APART = {("mavlink", "record"), ("record", "mavlink"), ("mavlink", "envs"), ("record", "envs")}
#: third-party packages a part must never import
FORBIDDEN = {"envs": {"torch"}, "world": {"torch"}, "radio": {"torch"}, "uav": {"torch"}, "traffic": {"torch"},
             "scenarios": {"torch"}, "fmeac": {"libsumo", "traci"}, "mavlink": {"torch"}, "record": {"torch"}}


def _part(path: Path) -> str:
    rel = path.relative_to(PKG)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imports(path: Path) -> set[str]:
    """Every module an import statement in ``path`` names (module level or inside functions)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _sources() -> list[Path]:
    return sorted(PKG.rglob("*.py"))


def test_every_part_has_a_layer() -> None:
    parts = {_part(p) for p in _sources()}
    assert parts <= set(LAYERS), f"add {sorted(parts - set(LAYERS))} to docs/ARCHITECTURE.md and LAYERS"


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(PKG)))
def test_imports_point_down(path: Path) -> None:
    me = _part(path)
    bad = []
    for name in _imports(path):
        top = name.split(".")
        if top[0] == "cosim":
            other = top[1] if len(top) > 1 else "__init__"
            if other == me:
                continue
            if LAYERS.get(other, 99) > LAYERS[me] or (me, other) in APART:
                bad.append(name)
        elif top[0] in FORBIDDEN.get(me, ()):
            bad.append(name)
    assert not bad, f"{path.relative_to(PKG)} ({me}, layer {LAYERS[me]}) imports {sorted(bad)}"


def test_the_check_sees_an_upward_import(tmp_path: Path) -> None:
    """The rule itself: a world module importing the loop is caught."""
    src = tmp_path / "x.py"
    src.write_text("def f():\n    from cosim.loop import CoSimulation\n    import torch\n")
    assert _imports(src) == {"cosim.loop", "torch"}
    assert LAYERS["loop"] > LAYERS["world"]
