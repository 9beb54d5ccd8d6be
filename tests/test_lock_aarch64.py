"""requirements.lock resolves for a linux-aarch64 boat computer (a Raspberry Pi 5, a Jetson):
pip, not the uv that wrote the lock, resolves it from wheels alone for CPython 3.11 on
manylinux aarch64 up to glibc 2.28 (Raspberry Pi OS 12 has 2.36, Ubuntu 22.04 on a Jetson
2.35), without installing anything (``--dry-run``), and its report must name exactly the
locked versions, each an aarch64 or a pure-Python wheel. Needs the package index: skipped,
saying so, where it cannot be reached."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from packaging.utils import canonicalize_name, parse_wheel_filename
from test_lock import LOCK, locked

GLIBC_MINORS = range(28, 16, -1)  # manylinux_2_28 down to manylinux_2_17 (= manylinux2014)
PLATFORMS = [f"manylinux_2_{minor}_aarch64" for minor in GLIBC_MINORS] + ["manylinux2014_aarch64"]
TIMEOUT_S = 600


def resolve_for_aarch64(requirements: Path, where: Path,
                        platforms: list[str] = PLATFORMS) -> subprocess.CompletedProcess:
    """``pip install --dry-run`` of ``requirements`` for CPython 3.11 on these platforms, its
    report in ``where``/report.json."""
    options = [option for platform in platforms for option in ("--platform", platform)]
    command = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--only-binary=:all:",
               *options, "--python-version", "3.11", "--implementation", "cp", "--abi", "cp311",
               "--target", str(where / "target"), "--report", str(where / "report.json"),
               "--disable-pip-version-check", "--timeout", "30", "--retries", "2", "-r", str(requirements)]
    return subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT_S)


@pytest.fixture(scope="module")
def index_reachable(tmp_path_factory):
    """Skip unless pip reaches the package index (one small pure-Python wheel's metadata)."""
    where = tmp_path_factory.mktemp("probe")
    probe = where / "probe.txt"
    probe.write_text("six==1.16.0\n")
    try:
        result = resolve_for_aarch64(probe, where)
    except subprocess.TimeoutExpired:
        pytest.skip(f"the package index did not answer pip within {TIMEOUT_S} s")
    if result.returncode != 0:
        pytest.skip(f"the package index cannot be reached: {result.stderr.strip().splitlines()[-1:]}")


def test_the_lock_resolves_for_linux_aarch64_from_wheels(index_reachable, tmp_path):
    result = resolve_for_aarch64(LOCK, tmp_path)
    assert result.returncode == 0, f"requirements.lock does not resolve for linux-aarch64:\n{result.stderr[-3000:]}"
    report = json.loads((tmp_path / "report.json").read_text())
    resolved = {canonicalize_name(item["metadata"]["name"]): item["metadata"]["version"] for item in report["install"]}
    assert resolved == locked()
    for item in report["install"]:
        filename = item["download_info"]["url"].rsplit("/", 1)[-1]
        platforms = {tag.platform for tag in parse_wheel_filename(filename)[3]}
        assert platforms & {*PLATFORMS, "any"}, f"{filename} is no wheel for linux-aarch64"


def test_a_pin_without_a_wheel_for_the_platforms_is_refused(index_reachable, tmp_path):
    """The check can fail: mavsdk 4.1.0 ships its aarch64 wheel (with its mavsdk_server binary)
    for manylinux_2_28 only, which a board of glibc 2.27 or older cannot take."""
    requirements = tmp_path / "mavsdk.txt"
    requirements.write_text("mavsdk==4.1.0\n")
    result = resolve_for_aarch64(requirements, tmp_path, [p for p in PLATFORMS if p != "manylinux_2_28_aarch64"])
    assert result.returncode != 0 and "mavsdk" in result.stderr
