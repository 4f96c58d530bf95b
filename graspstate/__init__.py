"""graspstate: in-hand object pose estimation with an EKF over a Zenoh pipeline."""

__version__ = "0.1.0"
