"""Where ArduPilot Rover's SITL firmware is: the ``ardurover`` binary and its default parameters.

The project never ships ArduPilot (GPL): users build it or bring a build. A binary is found, in
order, from the path given (``--ardupilot``), the ``MPC_TRACK_ARDUROVER`` environment variable,
or ``ardurover`` on ``PATH``. Its defaults (``rover.parm``, ``motorboat.parm``, as
``sim_vehicle.py -f motorboat`` loads them) are looked for beside it (``params/``) and, for a
binary inside ArduPilot's own tree (``build/sitl/bin/ardurover``), in
``Tools/autotest/default_params``. A prebuilt tarball (``ardurover-sitl.tar.gz`` holding
``ardurover-sitl/ardurover`` and ``ardurover-sitl/params/``) unpacks with :func:`unpack`.
"""

from __future__ import annotations

import os
import shutil
import tarfile
from dataclasses import dataclass
from pathlib import Path

from mpc_track.errors import ConfigError

__all__ = ["ENVIRONMENT_VARIABLE", "Firmware", "FirmwareNotFound", "find_firmware", "unpack"]

ENVIRONMENT_VARIABLE = "MPC_TRACK_ARDUROVER"
_DEFAULTS = ("rover.parm", "motorboat.parm")
_HOW_TO_GET_IT = (
    "build ArduPilot Rover for SITL (git clone https://github.com/ArduPilot/ardupilot; "
    "git submodule update --init --recursive; ./waf configure --board sitl; ./waf rover) and pass "
    f"--ardupilot PATH/build/sitl/bin/ardurover, or set {ENVIRONMENT_VARIABLE}=PATH; a prebuilt "
    "ardurover-sitl.tar.gz unpacks with `tar xzf` (its ardurover-sitl/ardurover is the binary)")


class FirmwareNotFound(ConfigError):
    """No usable ArduPilot Rover SITL binary (or its default parameters) was found."""


@dataclass(frozen=True)
class Firmware:
    """An ArduPilot Rover SITL build: the ``binary`` and its ``defaults`` parameter files
    (loaded in this order, later files win)."""

    binary: Path
    defaults: tuple[Path, ...]


def _defaults_for(binary: Path) -> tuple[Path, ...]:
    candidates = [binary.parent / "params"]
    for parent in binary.parents:  # ArduPilot's tree: build/sitl/bin/ardurover
        candidates.append(parent / "Tools" / "autotest" / "default_params")
    for folder in candidates:
        files = tuple(folder / name for name in _DEFAULTS)
        if all(f.is_file() for f in files):
            return files
    raise FirmwareNotFound(
        f"found {binary} but not its default parameters ({', '.join(_DEFAULTS)}) in "
        f"{binary.parent / 'params'} or ArduPilot's Tools/autotest/default_params: copy them beside "
        "the binary into params/")


def find_firmware(path: str | os.PathLike | None = None) -> Firmware:
    """The SITL build at ``path``, else ``$MPC_TRACK_ARDUROVER``, else ``ardurover`` on PATH.

    Raises
    ------
    FirmwareNotFound
        With what to do: where to get or how to build ArduPilot's SITL.
    """
    given = path or os.environ.get(ENVIRONMENT_VARIABLE) or shutil.which("ardurover")
    if not given:
        raise FirmwareNotFound(f"no ArduPilot Rover SITL binary given: {_HOW_TO_GET_IT}")
    binary = Path(given).expanduser().resolve()
    if binary.is_dir():
        binary = binary / "ardurover"
    if not binary.is_file():
        raise FirmwareNotFound(f"{binary} is not a file: {_HOW_TO_GET_IT}")
    if not os.access(binary, os.X_OK):
        raise FirmwareNotFound(f"{binary} is not executable (chmod +x it)")
    return Firmware(binary, _defaults_for(binary))


def unpack(tarball: str | os.PathLike, into: str | os.PathLike) -> Firmware:
    """Unpack a prebuilt ``ardurover-sitl.tar.gz`` into ``into`` and return its firmware."""
    into = Path(into)
    into.mkdir(parents=True, exist_ok=True)
    with tarfile.open(tarball) as archive:
        archive.extractall(into, filter="data")
    binaries = sorted(into.glob("*/ardurover")) or sorted(into.glob("ardurover"))
    if not binaries:
        raise FirmwareNotFound(f"{tarball} holds no ardurover binary")
    binaries[0].chmod(0o755)
    return find_firmware(binaries[0])
