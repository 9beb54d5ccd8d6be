"""The simulated fleet (SITL): boats from :mod:`mpc_track.models` behind MAVLink and ``$TBR``.

N simulated ArduPilot Rover boats (sysid 1…N, component 1), each a duckling of
:mod:`mpc_track.models.plant` on a fixed physics step, speak MAVLink 2 over one UDP socket
(a telemetry radio network: messages are told apart by sysid) so that MAVSDK, MAVProxy and
the service's link can fly them; each boat's acoustic receiver sends its detections as
``$TBR`` lines; the truth is written to a log of its own.

- :mod:`~mpc_track.services.sitl.params` — the boats' parameter table (ArduPilot names).
- :mod:`~mpc_track.services.sitl.vehicle` — one boat's MAVLink behaviour (the commands and
  messages it answers, what it sends on its own), pure: no sockets, no clock; with
  :mod:`~mpc_track.services.sitl.modes` (its modes and GUIDED's submodes: where it drives),
  :mod:`~mpc_track.services.sitl.failsafe` (the GCS failsafe) and
  :mod:`~mpc_track.services.sitl.streams` (its telemetry streams' rates).
- :mod:`~mpc_track.services.sitl.telemetry` — the telemetry messages built from the plant.
- :mod:`~mpc_track.services.sitl.faults` — injected faults (silent links and receivers,
  packet loss).
- :mod:`~mpc_track.services.sitl.fleet` — the plant, the vehicles and the sockets together.
- :mod:`~mpc_track.services.sitl.cli` — ``mpc-track sitl``.
"""
