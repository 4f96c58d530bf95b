"""Estimation: contact detection (:mod:`.contacts`), torque contact inference (:mod:`.torque`)
and the EKF (:mod:`.ekf` and friends), after Pfanne et al., RA-L 2018, Section III.

Everything here is pure: no Zenoh, no msgpack, no wall clock; time enters as ``stamp_ns``.
Import the submodules directly (``from graspstate.common.estimation.contacts import ...``).
"""
