"""Native code for the window's CasADi functions: the same results to the bit as CasADi's virtual
machine, a disk cache that is reused, and a clean fall-back when it cannot be built."""

import logging
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mpc_track.estimation import native, window_residuals
from mpc_track.estimation.levenberg import compiled_step
from mpc_track.estimation.native import NativeCache
from mpc_track.estimation.window_residuals import posterior, residual_function

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import estimation as estimation_benchmark  # noqa: E402

pytestmark = pytest.mark.skipif(native._compiler() is None, reason="no C compiler")


def _evaluate(function, arguments):
    return [np.array(out) for out in function(*arguments)]


def _same(first, second):
    """Equal to the bit."""
    return all(np.array_equal(a, b) for a, b in zip(first, second))


@pytest.mark.parametrize(("K", "R", "motion_loss"), [(3, 3, "mixture"), (2, 2, "huber")])
def test_native_code_gives_the_virtual_machines_results_to_the_bit(tmp_path, K, R, motion_loss):
    cache = NativeCache(tmp_path, enabled=True)
    vm = residual_function(K, R, motion_loss)
    compiled = cache.get(vm, wait=True)
    assert compiled is not None and cache.compiled == 1
    rng = np.random.default_rng(K)
    for _ in range(5):
        z = rng.normal(0.0, 20.0, 5 * K)
        p = np.abs(rng.normal(1.0, 1.0, vm.size1_in(1)))
        # the scalars (window_residuals._SCALARS) as a window sets them; the robust branch
        p[-11:] = [1 / 1.5, 0.01, 1.0, 50.0, 0.05, 1.5, 0.5, 0.1, 0.002, 1500.0, 0.005]
        assert np.all(np.isfinite(_evaluate(posterior(vm, K, R), (z, p))[4]))
        assert _same(_evaluate(vm, (z, p)), _evaluate(compiled, (z, p)))
        step = (z, p, 1e-3, np.ones(5 * K))
        assert _same(_evaluate(compiled_step(vm), step), _evaluate(compiled_step(compiled), step))
        assert _same(_evaluate(posterior(vm, K, R), (z, p)), _evaluate(posterior(compiled, K, R), (z, p)))


def test_a_second_process_loads_the_cached_library_without_compiling(tmp_path):
    vm = residual_function(2, 3, "mixture")
    assert NativeCache(tmp_path, enabled=True).get(vm, wait=True) is not None
    again = NativeCache(tmp_path, enabled=True)
    assert again.get(vm, wait=True) is not None and again.compiled == 0
    assert len(list(tmp_path.glob("*.so"))) == 1  # no temporary file left


def test_a_corrupt_library_in_the_cache_is_removed_and_rebuilt_by_the_next_process(tmp_path, caplog):
    vm = residual_function(2, 3, "mixture")
    second = NativeCache(tmp_path, enabled=True)
    # where a build would put it (not built here: this process must not have the path loaded)
    library = second._library(vm.name(), second._source(vm))
    library.write_bytes(b"not a shared library")
    with caplog.at_level(logging.WARNING, logger="mpc_track.estimation.native"):
        assert second.get(vm, wait=True) is None  # the virtual machine for this process
    assert "removed" in caplog.text and not library.exists()
    third = NativeCache(tmp_path, enabled=True)
    assert third.get(vm, wait=True) is not None and third.compiled == 1


def test_in_the_background_the_caller_keeps_the_virtual_machine_until_the_library_is_ready(tmp_path):
    cache = NativeCache(tmp_path, enabled=True)
    vm = residual_function(2, 2, "mixture")
    assert cache.get(vm) is None  # queued, not built on the caller's time
    deadline = time.monotonic() + 120.0
    while (compiled := cache.get(vm)) is None:
        assert time.monotonic() < deadline, "the background compilation did not finish in 120 s"
        time.sleep(0.1)
    assert compiled.name() == vm.name() and cache.compiled == 1


def _background_build_in_a_child(cache, connection):
    vm = residual_function(2, 3, "huber")
    deadline = time.monotonic() + 120.0
    while cache.get(vm) is None and time.monotonic() < deadline:
        time.sleep(0.1)
    connection.send(cache.get(vm) is not None)


def test_a_forked_child_builds_in_its_own_background_thread(tmp_path):
    """A process pool's worker forked after the parent queued builds still gets native code."""
    cache = NativeCache(tmp_path, enabled=True)
    assert cache.get(residual_function(2, 2, "huber")) is None  # the parent's thread is running
    context = multiprocessing.get_context("fork")
    parent, child = context.Pipe()
    process = context.Process(target=_background_build_in_a_child, args=(cache, child))
    process.start()
    assert parent.poll(150.0) and parent.recv() is True
    process.join(10.0)


def test_a_failing_compiler_or_the_switch_leaves_the_virtual_machine(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("CC", "false")  # exits 1
    cache = NativeCache(tmp_path, enabled=True)
    with caplog.at_level(logging.WARNING, logger="mpc_track.estimation.native"):
        assert cache.get(residual_function(2, 2, "mixture"), wait=True) is None
    assert "stays in CasADi's virtual machine" in caplog.text
    assert cache.get(residual_function(2, 2, "mixture"), wait=True) is None  # not tried again
    monkeypatch.setenv("MPC_TRACK_NATIVE", "0")
    assert NativeCache(tmp_path).disabled == "MPC_TRACK_NATIVE=0"


def test_an_unwritable_cache_turns_native_code_off_with_one_warning(tmp_path, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("")
    cache = NativeCache(blocker / "cache", enabled=True)  # a folder under a file cannot be made
    with caplog.at_level(logging.WARNING, logger="mpc_track.estimation.native"):
        assert cache.get(residual_function(2, 2, "mixture"), wait=True) is None
        assert cache.get(residual_function(2, 3, "mixture"), wait=True) is None
    assert cache.disabled.startswith("no cache") and caplog.text.count("native code off") == 1


def test_the_window_estimator_gives_the_same_estimates_with_native_code(tmp_path, monkeypatch):
    """A benchmark track (window of 4 pings) stepped by the virtual machine, then again with every
    shape's native code loaded: the same estimates to the bit."""
    from mpc_track.estimation.config import CascadeConfig
    from mpc_track.estimation.window import WindowConfig, WindowEstimator

    def run():
        monkeypatch.setattr(window_residuals._buffers, "cache", {}, raising=False)  # new buffers: upgraded or not
        monkeypatch.setitem(estimation_benchmark.ESTIMATORS, "window-4",
                            lambda: WindowEstimator(WindowConfig(window_pings=4, min_pings=3)))
        tracks, *_ = estimation_benchmark.run_one("fish", 2, 30, CascadeConfig(), ("window-4",))
        return np.array(tracks["window-4"].sq)

    monkeypatch.setattr(native, "_shared", NativeCache(tmp_path, enabled=False))  # restored after the test
    virtual = run()
    monkeypatch.setattr(native, "_shared", NativeCache(tmp_path, enabled=True))
    assert window_residuals.prepare_native(4, (3,), "mixture") == 4
    with_native = run()
    assert all(b.native for b in window_residuals._buffers.cache.values())
    assert len(virtual) > 10 and np.array_equal(virtual, with_native)
