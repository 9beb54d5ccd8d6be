"""requirements.lock, the pinned dependency set (docs/boat-computer.md), checked against what
does not come from the tool that wrote it (uv): pyproject.toml's own requirements, the
installed distributions' own metadata (``importlib.metadata``, read with ``packaging``), and
the files that install from it (.ci/run, the Dockerfile). Its resolution for linux-aarch64 is
tests/test_lock_aarch64.py (it needs the package index)."""

from __future__ import annotations

import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
REGENERATE = ("install the locked set with pip install -c requirements.lock -e '.[test]', or, once the tests "
              "pass with what is installed, write the lock again with .ci/lock (docs/boat-computer.md)")


def locked() -> dict[str, str]:
    """The lock's pins, canonical name → version; every line is NAME==VERSION [# comment]."""
    pins = {}
    for number, line in enumerate(LOCK.read_text(encoding="utf-8").splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        requirement = Requirement(text)
        (specifier,) = requirement.specifier  # exactly one clause, and it is ==
        assert specifier.operator == "==" and requirement.marker is None and not requirement.extras, \
            f"requirements.lock:{number}: {line!r} is no exact pin"
        pins[canonicalize_name(requirement.name)] = specifier.version
    return pins


def declared() -> list[Requirement]:
    """pyproject.toml's runtime dependencies and its test extra."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    return [Requirement(r) for r in project["dependencies"] + project["optional-dependencies"]["test"]]


def closure(roots: list[Requirement]) -> set[str]:
    """Every distribution that ``roots`` need here, followed through the installed metadata,
    with the extras asked for and the markers evaluated for this interpreter (CPython 3.11 on
    Linux, which the lock is for)."""
    asked: dict[str, set[str]] = {}
    todo = [(canonicalize_name(r.name), set(r.extras)) for r in roots]
    while todo:
        name, extras = todo.pop()
        if name in asked and extras <= asked[name]:
            continue
        asked.setdefault(name, set()).update(extras)
        for line in metadata.distribution(name).requires or []:
            requirement = Requirement(line)
            wanted = requirement.marker is None or any(requirement.marker.evaluate({"extra": e})
                                                       for e in {"", *asked[name]})
            if wanted:
                todo.append((canonicalize_name(requirement.name), set(requirement.extras)))
    return set(asked)


def test_every_line_of_the_lock_is_an_exact_pin():
    pins = locked()
    assert len(pins) > 50  # the whole tree, not just the direct dependencies
    assert {"casadi", "mavsdk", "pyarrow", "numpy", "pytest"} <= set(pins)


def test_the_lock_pins_every_declared_dependency_within_its_range():
    pins = locked()
    for requirement in declared():
        name = canonicalize_name(requirement.name)
        assert name in pins, f"pyproject.toml asks for {requirement} but requirements.lock has no pin: {REGENERATE}"
        assert requirement.specifier.contains(pins[name], prereleases=True), \
            f"requirements.lock pins {name}=={pins[name]}, outside pyproject.toml's {requirement}: {REGENERATE}"


def test_the_lock_is_exactly_the_closure_of_the_declared_dependencies():
    """Nothing missing that an installed package needs (pip would fetch it unpinned), nothing
    extra that none needs (a stale pin)."""
    needed, pins = closure(declared()), set(locked())
    assert sorted(needed - pins) == [], f"needed but not pinned: {REGENERATE}"
    assert sorted(pins - needed) == [], f"pinned but needed by nothing: {REGENERATE}"


def test_this_environment_has_exactly_the_locked_versions():
    """The tests run here are run on the locked set: it is what they passed with."""
    wrong = {}
    for name, version in locked().items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            installed = "not installed"
        if installed != version:
            wrong[name] = f"{installed}, locked {version}"
    assert wrong == {}, f"installed versions differ from requirements.lock: {REGENERATE}"


def test_the_closure_sees_extras_and_markers():
    """dask's distributed extra brings distributed; a requirement whose marker is false here brings nothing."""
    with_extra = closure([Requirement("dask[distributed]")])
    assert {"dask", "distributed", "tornado"} <= with_extra
    assert "distributed" not in closure([Requirement("dask")])
    windows_only = [r for r in metadata.requires("tqdm") or [] if r.startswith("colorama")]
    assert windows_only and "Windows" in windows_only[0]  # tqdm asks for colorama on Windows only
    assert "colorama" not in closure([Requirement("tqdm")])


@pytest.mark.parametrize(("path", "command"), [
    (".ci/run", "python -m pip install --quiet -c requirements.lock -e '.[test]'"),
    ("docker/Dockerfile", "pip wheel --wheel-dir /wheels -c requirements.lock ."),
])
def test_ci_and_the_image_install_with_the_lock_as_constraints(path, command):
    assert command in (ROOT / path).read_text(encoding="utf-8")


def test_the_image_build_context_holds_the_lock():
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text(encoding="utf-8")
    copies = [line.split()[1:-1] for line in dockerfile.splitlines() if line.startswith("COPY ")]
    assert any("requirements.lock" in sources for sources in copies)
    assert "!requirements.lock" in (ROOT / ".dockerignore").read_text(encoding="utf-8").splitlines()
