"""The package installs under its own name: the built wheel and the editable install both run
``mpc-track simulate`` from a folder whose own ``models/`` and ``services/`` packages come first
on the import path (a user's notebook folder, say) and must not shadow ours.

Each install goes into a fresh venv that sees this environment's dependencies through a .pth
line (so nothing is downloaded but the build backend) and gets mpc-track itself with --no-deps.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHADOW = 'raise ImportError("this is the user\'s own {name} package, not mpc-track\'s")\n'


def fresh_venv(where: Path) -> Path:
    """A new venv at ``where`` that can import this environment's third-party packages."""
    venv.EnvBuilder(with_pip=True).create(where)
    python = where / "bin" / "python"
    purelib = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    Path(purelib, "borrowed-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


def user_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "notebook-folder"
    for name in ("models", "services"):
        (folder / name).mkdir(parents=True)
        (folder / name / "__init__.py").write_text(SHADOW.format(name=name))
    return folder


def run_simulation(python: Path, folder: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(folder), "MPLBACKEND": "Agg"}
    script = python.parent / "mpc-track"
    return subprocess.run([script, "simulate", "--scenario", "paper-r50", "--duration", "40", "--out", "out",
                           "--no-progress"], cwd=folder, env=env, capture_output=True, text=True, timeout=300)


def source_copy(destination: Path) -> Path:
    """What a wheel is built from, copied (setuptools leaves build/ in the tree it builds)."""
    for part in ("mpc_track", "models", "services"):
        shutil.copytree(ROOT / part, destination / part, ignore=shutil.ignore_patterns("__pycache__"))
    for part in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / part, destination / part)
    return destination


def pip(python: Path, *args: str) -> None:
    done = subprocess.run([python, "-m", "pip", "--disable-pip-version-check", "-q", *args],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.mark.parametrize("kind", ["wheel", "editable"])
def test_installed_package_is_not_shadowed_by_a_users_models_folder(tmp_path, kind):
    python = fresh_venv(tmp_path / "venv")
    if kind == "wheel":
        pip(python, "wheel", "--no-deps", "-w", str(tmp_path / "dist"), str(source_copy(tmp_path / "source")))
        (wheel,) = (tmp_path / "dist").glob("mpc_track-*.whl")
        pip(python, "install", "--no-deps", str(wheel))
    else:
        pip(python, "install", "--no-deps", "-e", str(ROOT))
    folder = user_folder(tmp_path)
    # the shadowing is real: the folder's own packages are what a bare `import models` finds
    bare = subprocess.run([python, "-c", "import models"], cwd=folder, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(folder)})
    assert "the user's own models package" in bare.stderr
    done = run_simulation(python, folder)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (folder / "out" / "summary.json").is_file() and (folder / "out" / "run.jsonl").is_file()
    located = subprocess.run([python, "-c", "import mpc_track.models.vessel as v; print(v.__file__)"],
                             cwd=folder, capture_output=True, text=True, check=True,
                             env={**os.environ, "PYTHONPATH": str(folder)}).stdout
    expected = ROOT / "models" if kind == "editable" else tmp_path / "venv"
    assert Path(located.strip()).is_relative_to(expected), located
