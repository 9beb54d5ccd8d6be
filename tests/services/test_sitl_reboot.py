"""A stand-in boat told to reboot acknowledges, falls silent for the boot, and comes back as a
fresh autopilot (MANUAL, disarmed) with its parameters, as ArduPilot does; its neighbours are
untouched. No sockets: the fleet's datagrams are read off a stand-in transport with pymavlink."""

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from mpc_track.services.sitl.fleet import REBOOT_SILENCE_S, Fleet, FleetConfig
from mpc_track.services.sitl.vehicle import Mode


class Wire:
    """Collects what the fleet sends, parsed back by pymavlink."""

    def __init__(self):
        self.parser = M.MAVLink(None)
        self.messages = []

    def sendto(self, data, addr):
        self.messages += self.parser.parse_buffer(data) or []

    def take(self):
        out, self.messages = self.messages, []
        return out


def test_a_rebooted_boat_is_silent_then_back_in_manual_disarmed_with_its_parameters():
    fleet = Fleet(FleetConfig(boats=2, target="stationary", speedup=math.inf, gcs=(("127.0.0.1", 9),)))
    wire = Wire()
    fleet._transport = wire
    for v in fleet.vehicles:
        v.armed = True
        v.set_mode(Mode.GUIDED, fleet.plant.state.positions[v.index])
    params = fleet.vehicles[0].params
    gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
    reboot = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0)
    fleet.datagram_received(reboot.pack(gcs), ("127.0.0.1", 9))
    acks = [m for m in wire.take() if m.get_type() == "COMMAND_ACK"]
    assert [(a.get_srcSystem(), a.command, a.result) for a in acks] == [
        (1, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, M.MAV_RESULT_ACCEPTED)]
    silent = []
    while fleet.plant.t_s < REBOOT_SILENCE_S - 0.15:
        fleet.step()
        silent += wire.take()
    assert silent and {m.get_srcSystem() for m in silent} == {2}  # boat 2 talks on, boat 1 is booting
    heard = []
    while fleet.plant.t_s < REBOOT_SILENCE_S + 1.5:
        fleet.step()
        heard += [m for m in wire.take() if m.get_srcSystem() == 1 and m.get_type() == "HEARTBEAT"]
    assert heard, "the boat never came back"
    beat = heard[-1]
    assert beat.custom_mode == Mode.MANUAL.value and not beat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert fleet.vehicles[0].params is params and fleet.vehicles[1].mode is Mode.GUIDED
    assert np.isfinite(fleet.plant.state.positions).all()
