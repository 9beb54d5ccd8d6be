"""DESIGN.md's layer rule: models ← mpc_track ← services, imports one way only."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"models": {"mpc_track", "services"}, "mpc_track": {"services"}}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_lower_layers_never_import_higher_ones(layer):
    files = sorted((ROOT / layer).rglob("*.py"))
    assert files
    offenders = {str(f.relative_to(ROOT)): sorted(imported_packages(f) & FORBIDDEN[layer]) for f in files}
    assert {f: bad for f, bad in offenders.items() if bad} == {}


def test_models_use_only_the_plant_libraries():
    allowed = {"numpy", "scipy", "control", "models", "math", "dataclasses", "typing", "abc",
               "__future__", "collections", "functools", "itertools", "warnings", "numbers", "types"}
    used = set().union(*(imported_packages(f) for f in (ROOT / "models").rglob("*.py")))
    assert used <= allowed, used - allowed
