"""docs/mpc-track.service, the boat computer's systemd unit (docs/boat-computer.md): its
ExecStart parsed by the project's own command line, the settings docs/boat-computer.md relies
on, and systemd's own ``systemd-analyze verify`` on it (with ExecStart pointed at this
environment's mpc-track, the one path that differs here), which must print nothing."""

from __future__ import annotations

import configparser
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mpc_track.services.cli import build_parser
from mpc_track.services.cli.common import EXIT_USAGE

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "docs" / "mpc-track.service"
GUIDE = ROOT / "docs" / "boat-computer.md"


def unit() -> configparser.ConfigParser:
    parser = configparser.ConfigParser(interpolation=None, strict=True)
    parser.optionxform = str  # systemd's keys are case-sensitive
    parser.read_string(UNIT.read_text(encoding="utf-8"))
    return parser


def exec_start() -> list[str]:
    return shlex.split(unit()["Service"]["ExecStart"])


def test_exec_start_is_mpc_track_serve_with_the_guide_s_config():
    program, *args = exec_start()
    assert Path(program).name == "mpc-track"
    parsed = build_parser().parse_args(args)
    assert parsed.command == "serve" and parsed.config
    guide = GUIDE.read_text(encoding="utf-8")
    assert parsed.config in guide and str(Path(program).parent.parent) in guide  # the guide installs both


def test_the_service_restarts_on_failure_unprivileged_into_the_journal():
    service = unit()["Service"]
    assert service["Restart"] == "on-failure"
    assert service["User"] not in ("", "root", "0")
    assert service["WorkingDirectory"] == f"/var/lib/{service['StateDirectory']}"
    assert (service["StandardOutput"], service["StandardError"]) == ("journal", "journal")
    assert str(EXIT_USAGE) in service["RestartPreventExitStatus"].split()  # a bad config is not retried
    assert service["KillSignal"] == "SIGTERM"  # serve's own clean stop
    assert unit()["Install"]["WantedBy"] == "multi-user.target"


SYSTEMD_ANALYZE = shutil.which("systemd-analyze")


@pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed here (Debian's systemd)")
def test_systemd_verifies_the_unit(tmp_path):
    installed = shutil.which("mpc-track", path=str(Path(sys.executable).parent))
    assert installed, "mpc-track is not installed beside this Python: pip install -e '.[test]'"
    copy = tmp_path / UNIT.name
    copy.write_text(UNIT.read_text(encoding="utf-8").replace(exec_start()[0], installed), encoding="utf-8")
    result = subprocess.run([str(SYSTEMD_ANALYZE), "verify", str(copy)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and UNIT.name not in result.stdout + result.stderr, result.stdout + result.stderr


@pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed here (Debian's systemd)")
def test_systemd_analyze_does_complain_about_a_bad_unit(tmp_path):
    bad = tmp_path / UNIT.name
    bad.write_text("[Service]\nExecStart=/bin/true\nRestart=sometimes\n", encoding="utf-8")
    result = subprocess.run([str(SYSTEMD_ANALYZE), "verify", str(bad)], capture_output=True, text=True, timeout=60)
    assert f"{UNIT.name}:3: " in result.stderr and "sometimes" in result.stderr  # what the verify test reads
