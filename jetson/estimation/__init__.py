"""The robot's estimators beyond the odometry: traction (wheelspin, the drive-force limit)."""
