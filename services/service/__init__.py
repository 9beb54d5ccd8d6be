"""The tracking service for real boats (:mod:`.tracking`), its configuration (:mod:`.config`)
and ``mpc-track run``, the service against the simulated fleet (:mod:`.mission`)."""
