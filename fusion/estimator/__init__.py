"""State estimators that fuse IMU, rangefinder and semantic pose fixes."""
