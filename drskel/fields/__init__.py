"""Fields: the per-lane SDF protocol, exact analytic SDFs, and the neural field fitted by :mod:`drskel.fit`."""
