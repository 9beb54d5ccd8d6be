"""The receivers' path into the service: ``$TBR`` lines parsed (:mod:`.lines`), framed from a
stream or datagrams (:mod:`.framing`), fed as detections (:mod:`.feed`), emitted by the
simulated receivers (:mod:`.emitter`), and the fleet's receivers with their serials
(:mod:`.receivers`, :mod:`.registry`)."""
