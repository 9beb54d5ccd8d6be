"""What every estimator shares: the TDOA measurement model (:mod:`.tdoa`) and its
closed-form fix (:mod:`.fix`), the Cramér–Rao bounds (:mod:`.crlb`), detections grouped into pings
(:mod:`.grouping`), the constant-velocity state (:mod:`.state`), what the estimators assume
about the water (:mod:`.channel`), Cholesky solves (:mod:`.spd`), input checks (:mod:`.checks`)
and the protocol an estimator meets (:mod:`.estimate`).
"""
