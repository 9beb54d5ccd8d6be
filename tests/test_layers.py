"""DESIGN.md's layer rule: models ← mpc_track ← services, imports one way only.

The folders ``models/`` and ``services/`` install as ``mpc_track.models`` and
``mpc_track.services``; the controller is the rest of ``mpc_track``. A module's layer is the
folder it lives in, an import's layer is read off its dotted name.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("models", "controller", "services")  # bottom to top
FOLDER_OF = {"models": "models", "controller": "mpc_track", "services": "services"}


def layer_of_import(name: str) -> str | None:
    """The project layer a dotted module name belongs to, or None for a third-party module."""
    parts = name.split(".")
    if parts[0] != "mpc_track":
        return None
    if len(parts) > 1 and parts[1] in ("models", "services"):
        return parts[1]
    return "controller"


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "mpc_track":  # from mpc_track import models → mpc_track.models
                names |= {f"mpc_track.{alias.name}" for alias in node.names}
            else:
                names.add(node.module)
    return names


def python_files(layer: str) -> list[Path]:
    return sorted((ROOT / FOLDER_OF[layer]).rglob("*.py"))


@pytest.mark.parametrize("layer", LAYERS[:-1])
def test_lower_layers_never_import_higher_ones(layer):
    higher = set(LAYERS[LAYERS.index(layer) + 1:])
    files = python_files(layer)
    assert files
    offenders = {str(f.relative_to(ROOT)): sorted(m for m in imported_modules(f) if layer_of_import(m) in higher)
                 for f in files}
    assert {f: bad for f, bad in offenders.items() if bad} == {}


def test_nothing_imports_the_bare_folder_names():
    """``import models`` would pick up whatever ``models`` package comes first on sys.path."""
    files = [f for layer in LAYERS for f in python_files(layer)]
    files += sorted((ROOT / "tests").rglob("*.py")) + sorted((ROOT / "benchmarks").rglob("*.py"))
    bare = {str(f.relative_to(ROOT)): sorted(m for m in imported_modules(f)
                                             if m.split(".")[0] in ("models", "services"))
            for f in files}
    assert {f: bad for f, bad in bare.items() if bad} == {}


def test_models_use_only_the_plant_libraries():
    allowed = {"numpy", "scipy", "control", "math", "dataclasses", "typing", "abc", "enum",
               "__future__", "collections", "functools", "itertools", "warnings", "numbers", "types"}
    used = set().union(*(imported_modules(f) for f in python_files("models")))
    third_party = {m.split(".")[0] for m in used if layer_of_import(m) is None}
    assert third_party <= allowed, third_party - allowed
