"""In-process simulation: the closed loop with boat physics and acoustics
(:mod:`.simulation`), the scenarios named after the paper's experiments (:mod:`.scenarios`),
the planner-only loop on an ideal fleet (:mod:`.demo`) and the energy floor a run is held
against (:mod:`.energy_floor`)."""
