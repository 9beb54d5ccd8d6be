"""Helpers of the SITL tests (no tests here): a fleet running in a thread of its own, and a
ground station on pymavlink's own ``mavutil`` connection, both on 127.0.0.1 and free ports.

The fleet's event loop runs in a background thread, so the tests can use pymavlink's
blocking client as a real ground station does; every wait is bounded by a wall-clock timeout.
"""

from __future__ import annotations

import asyncio
import math
import os
import queue
import threading
import time
from contextlib import contextmanager

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.sitl.fleet import Fleet, FleetConfig

LOCALHOST = "127.0.0.1"


class FleetThread:
    """A :class:`Fleet` running in its own thread and event loop."""

    def __init__(self, config: FleetConfig):
        self.fleet = Fleet(config)
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, daemon=True)

    def _main(self):
        asyncio.set_event_loop(self._loop)

        async def serve():
            self._stop = asyncio.Event()
            await self.fleet.run(self._stop)

        try:
            self._loop.run_until_complete(serve())
        except BaseException as exc:  # noqa: BLE001 — reported by stop()
            self._error = exc
        finally:
            self._loop.close()

    def start(self, timeout_s: float = 10.0) -> FleetThread:
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while self.fleet.local_address is None:
            if time.monotonic() > deadline or not self._thread.is_alive():
                raise RuntimeError(f"the fleet did not start: {self._error!r}")
            time.sleep(0.01)
        return self

    def call(self, fn, timeout_s: float = 5.0):
        """Run ``fn()`` in the fleet's thread (between physics steps) and return its result."""
        done = threading.Event()
        box = {}

        def run():
            try:
                box["value"] = fn()
            except BaseException as exc:  # noqa: BLE001
                box["error"] = exc
            done.set()

        self._loop.call_soon_threadsafe(run)
        if not done.wait(timeout_s):
            raise TimeoutError("the fleet's loop did not answer")
        if "error" in box:
            raise box["error"]
        return box["value"]

    def t_s(self) -> float:
        return self.call(lambda: self.fleet.plant.t_s)

    def position(self, sysid: int):
        return self.call(lambda: self.fleet.plant.state.positions[sysid - 1].copy())

    def stop(self):
        if self._thread.is_alive() and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10.0)
        if self._thread.is_alive():
            raise RuntimeError("the fleet did not stop")
        if self._error is not None:
            raise self._error


@contextmanager
def running_fleet(gcs_port: int, **settings):
    """A fleet sending to 127.0.0.1:``gcs_port``, listening on a free loopback port."""
    settings.setdefault("speedup", 20.0)
    settings.setdefault("target", "stationary")
    config = FleetConfig(gcs=((LOCALHOST, gcs_port),), listen=(LOCALHOST, 0), **settings)
    runner = FleetThread(config).start()
    try:
        yield runner
    finally:
        runner.stop()


class GroundStation:
    """pymavlink's ``mavutil`` UDP listener as a ground station (sysid 255, component 190).

    A reader thread empties the socket into a queue as it fills (an unread socket overflows
    within a second at 20x), so nothing the boats send is lost while a test looks elsewhere.
    """

    def __init__(self, port: int, *, key: bytes | None = None, sysid: int = 255):
        # MAVLink 2 from the first message (pymavlink switches the whole process to it anyway
        # on the first MAVLink 2 message it reads; signing needs it).
        os.environ["MAVLINK20"] = "1"
        mavutil.set_dialect("ardupilotmega")
        self.port = port
        self.conn = mavutil.mavlink_connection(f"udpin:{LOCALHOST}:{port}", source_system=sysid,
                                               source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER,
                                               dialect="ardupilotmega")
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.inbox: queue.Queue = queue.Queue()
        self._reading = True
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        while self._reading:
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None:
                self.inbox.put(msg)

    @property
    def mav(self):
        return self.conn.mav

    def close(self):
        self._reading = False
        self._reader.join(5.0)
        self.conn.close()

    def drain(self):
        """Forget what has been received so far."""
        while not self.inbox.empty():
            self.inbox.get_nowait()

    def recv(self, kind: str, timeout_s: float = 10.0, *, sysid: int | None = None, where=None):
        """The next message of type ``kind`` (from ``sysid``, satisfying ``where``), or raise."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {kind} within {timeout_s} s")
            try:
                msg = self.inbox.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if msg.get_type() != kind or (sysid is not None and msg.get_srcSystem() != sysid):
                continue
            if where is None or where(msg):
                return msg

    def heartbeat(self):
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command_long(self, sysid: int, command: int, *params, timeout_s: float = 10.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.drain()
        self.mav.command_long_send(sysid, 1, command, 0, *p)
        return self.ack(sysid, command, timeout_s)

    def command_int(self, sysid: int, command: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0,
                    x=0, y=0, z=0.0, timeout_s: float = 10.0):
        self.drain()
        self.mav.command_int_send(sysid, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
        return self.ack(sysid, command, timeout_s)

    def ack(self, sysid: int, command: int, timeout_s: float = 10.0) -> int:
        return self.recv("COMMAND_ACK", timeout_s, sysid=sysid, where=lambda m: m.command == command).result

    def wait_mode(self, sysid: int, mode: int, timeout_s: float = 10.0, armed: bool | None = None):
        def ok(m):
            is_armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            return m.custom_mode == mode and (armed is None or is_armed == armed)

        return self.recv("HEARTBEAT", timeout_s, sysid=sysid, where=ok)


def wait_until(predicate, timeout_s: float = 20.0, what: str = "the condition"):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not reached within {timeout_s} s")
        time.sleep(0.05)


def wait_arrival(runner: FleetThread, goal, sysid: int = 1, timeout_s: float = 30.0):
    """Until boat ``sysid`` (the plant's truth) is within WP_RADIUS + 1 m of ``goal`` (ENU m)."""
    radius = runner.call(lambda: runner.fleet.vehicles[sysid - 1].params["WP_RADIUS"])
    wait_until(lambda: math.dist(runner.position(sysid), goal) < radius + 1.0, timeout_s,
               what=f"boat {sysid} at {goal}")
