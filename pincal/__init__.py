"""pincal: Pinocchio-based kinematic calibration."""
