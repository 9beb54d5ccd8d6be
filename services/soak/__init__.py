"""The chaos soak (issue 29): the service against a fleet (the stand-in, or ArduPilot's SITL
firmware: :mod:`.fleets`) while faults arrive at random.

:mod:`.schedule` draws the faults (seeded Poisson arrivals), :mod:`.proxy` sits on the MAVLink
and ``$TBR`` paths between fleet and service (dropping a boat's link, glitching its GPS,
duplicating, reordering, truncating and re-timing receiver datagrams), :mod:`.injectors` speaks
to the fleet as an operator (mode changes, reboots) and floods the service's port,
:mod:`.checks` reads the run directory afterwards (commands, replays, loop lag, the faults in the
service's own records) and :mod:`.driver` runs it all (``benchmarks/soak.py``).
"""
