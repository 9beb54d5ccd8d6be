"""A run directory, whatever wrote it: the run log and its replay (:mod:`.runlog`), the
scoring against the formation the run flew (:mod:`.scoring`), the plots (:mod:`.plots`) and
the offline smoother (:mod:`.reprocess`)."""
