"""Native code for CasADi functions: their generated C, compiled by the system's C compiler in
the background and cached on disk; until it is ready, CasADi's virtual machine.

The window estimator evaluates one SX function per window shape some four times a ping
(:mod:`~mpc_track.estimation.window_residuals`). In CasADi's virtual machine that is 42 µs a
call for a 10-ping window; the same function compiled from CasADi's generated C (``gcc -O1``)
takes 4.4 µs, with the same results to the bit (the same operations in the same order, the C
library's ``exp`` and ``log``). Compiling takes about 3 s a shape, so it is never done on the
caller's time:

* :meth:`NativeCache.get` returns the compiled function when its shared library is in the
  cache (``MPC_TRACK_CACHE_DIR``, else ``$XDG_CACHE_HOME/mpc-track/native`` or
  ``~/.cache/mpc-track/native``), else queues its compilation on one background thread and
  returns None: the caller keeps the virtual machine and asks again later;
* the library's name carries a hash of the source, the compiler and its flags, and CasADi's
  version, so a changed function never loads a stale library; it is written under a temporary
  name and renamed, so processes that compile the same function at once (Dask workers) do not
  see each other's half-written files;
* the compiler runs at the lowest priority (``nice -n 19``), one function at a time, so on a
  two-core machine it takes the time the mission leaves idle; a forked child (a process
  pool's worker) starts its own thread, the parent's not being there;
* ``MPC_TRACK_NATIVE=0`` turns it off, as does the lack of a C compiler (``CC``, else ``cc``
  or ``gcc`` on the PATH) or of a writable cache; a failed compilation is logged once and
  that function stays in the virtual machine.
"""

from __future__ import annotations

import hashlib
import logging
import os
import queue
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import casadi as ca

__all__ = ["NativeCache", "cache_directory", "native_cache", "set_native_cache"]

_log = logging.getLogger(__name__)

SWITCH = "MPC_TRACK_NATIVE"
CACHE = "MPC_TRACK_CACHE_DIR"
FLAGS = ("-O1", "-shared", "-fPIC")
_COMPILE_TIMEOUT_S = 300.0
# the compiler at the lowest priority: on a two-core machine it must not slow the mission it speeds up
_NICE = ("nice", "-n", "19") if shutil.which("nice") else ()


def cache_directory() -> Path:
    """Where the compiled libraries are kept (module notes)."""
    if os.environ.get(CACHE):
        return Path(os.environ[CACHE])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mpc-track" / "native"


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


class NativeCache:
    """Compiled versions of CasADi functions, by name (module notes).

    Parameters
    ----------
    directory : Path, optional
        The cache (default :func:`cache_directory`).
    enabled : bool, optional
        Default: unless ``MPC_TRACK_NATIVE`` is "0".
    """

    def __init__(self, directory: Path | None = None, enabled: bool | None = None):
        self.directory = Path(directory) if directory is not None else cache_directory()
        self.compiler = _compiler()
        if enabled is None:
            enabled = os.environ.get(SWITCH, "1") != "0"
        self.disabled = None if enabled else f"{SWITCH}=0"
        if self.disabled is None and self.compiler is None:
            self.disabled = "no C compiler (set CC, or install gcc)"
        self.compiled = 0  # libraries this instance built
        self._ready: dict[str, ca.Function] = {}
        self._failed: set[str] = set()
        self._reset_queue()
        # a forked child (a process pool's worker) has no thread behind the parent's queue
        os.register_at_fork(after_in_child=self._reset_queue)

    def _reset_queue(self) -> None:
        self._lock = threading.Lock()
        self._queued: set[str] = set()
        self._jobs: queue.Queue = queue.Queue()
        self._worker: threading.Thread | None = None

    def get(self, function: ca.Function, wait: bool = False) -> ca.Function | None:
        """The compiled ``function`` if ready (or, with ``wait``, once loaded or compiled here
        and now), else None, its loading or compilation queued."""
        name = function.name()
        with self._lock:
            if name in self._ready or self.disabled or name in self._failed:
                return self._ready.get(name)
            if not wait:
                if name not in self._queued:
                    self._queued.add(name)
                    self._jobs.put(function)
                    if self._worker is None:
                        # a daemon: a process that exits mid-compilation leaves a temporary file at most
                        self._worker = threading.Thread(target=self._work, name="casadi-native", daemon=True)
                        self._worker.start()
                return None
        return self._build(function)

    def _build(self, function: ca.Function) -> ca.Function | None:
        """Load ``function``'s library from the cache, compiling it first if it is not there."""
        name, source = function.name(), self._source(function)
        path = self._library(name, source)
        if not path.exists() and not self._compile(name, source, path):
            return None
        return self._load(name, path)

    def _source(self, function: ca.Function) -> str:
        generator = ca.CodeGenerator(f"{function.name()}.c", {"with_header": False})
        generator.add(function)
        return generator.dump()

    def _library(self, name: str, source: str) -> Path:
        key = "\0".join([source, self.compiler or "", *FLAGS, ca.__version__])
        return self.directory / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.so"

    def _work(self) -> None:
        while True:
            self._build(self._jobs.get())

    def _compile(self, name: str, source: str, path: Path) -> bool:
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            with self._lock:
                if self.disabled is None:
                    _log.warning("native code off: no cache at %s (%s); set %s to a writable folder", self.directory,
                                 error, CACHE)
                self.disabled = f"no cache at {self.directory}"
            return False
        try:
            with tempfile.TemporaryDirectory(prefix="mpc-track-native-") as scratch:
                c_file, built = os.path.join(scratch, f"{name}.c"), os.path.join(scratch, f"{name}.so")
                with open(c_file, "w") as handle:
                    handle.write(source)
                result = subprocess.run([*_NICE, self.compiler, *FLAGS, "-o", built, c_file], capture_output=True,
                                        text=True, timeout=_COMPILE_TIMEOUT_S)
                if result.returncode != 0:
                    raise RuntimeError(f"{self.compiler} exited with {result.returncode}: {result.stderr[-500:]}")
                partial = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}")
                shutil.copyfile(built, partial)
                os.replace(partial, path)
            self.compiled += 1
            return True
        except (OSError, RuntimeError, subprocess.SubprocessError) as error:
            with self._lock:
                self._failed.add(name)
            _log.warning("native code for %s not built (%s); it stays in CasADi's virtual machine", name, error)
            return False

    def _load(self, name: str, path: Path) -> ca.Function | None:
        try:
            function = ca.external(name, str(path))
        except RuntimeError as error:  # a truncated or foreign library: removed, so the next process rebuilds it
            with self._lock:
                self._failed.add(name)
            path.unlink(missing_ok=True)
            _log.warning("native code for %s not loaded from %s (%s); removed", name, path, error)
            return None
        with self._lock:
            self._ready[name] = function
        return function


_shared: NativeCache | None = None
_shared_lock = threading.Lock()


def native_cache() -> NativeCache:
    """The process's cache (created on first use, with the environment then)."""
    global _shared
    with _shared_lock:
        if _shared is None:
            _shared = NativeCache()
        return _shared


def set_native_cache(cache: NativeCache) -> None:
    """Make ``cache`` the process's (e.g. one with ``enabled=False``: a benchmark's
    ``--no-native``); window shapes already evaluated keep the code they have."""
    global _shared
    with _shared_lock:
        _shared = cache
