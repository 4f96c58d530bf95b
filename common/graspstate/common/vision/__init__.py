"""Image features for the estimator: AprilTag detection (libapriltag via ctypes) and tag PnP."""
