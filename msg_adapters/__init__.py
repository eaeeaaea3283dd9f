"""Conversions between ROS 2 messages and orca_estimator's core types. The only place that
knows both; everything else in the core sees floats and numpy arrays."""
