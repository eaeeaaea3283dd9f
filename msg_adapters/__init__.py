"""Conversions between ROS 2 messages and orca_estimator's core types. The only place that
knows both; everything else in the core sees floats and numpy arrays."""

# The `tyres` topic (sensor_msgs/JointState): one named entry per quantity, value in
# `position`, SI units (rad, N). Kept here, free of ROS imports, for the offline tools.
TYRE_NAMES = ("slip_angle_front", "slip_angle_rear", "Ffy", "Fry", "Frx")
# The estimator's `tyres` adds the rear slip ratio kappa [-] (model; from the wheel speeds) and
# the front longitudinal force Ffx [N] (along the front wheel: the drive's front share, 0 for a
# rear-wheel drive car), last, so that the entries before it keep their places.
ESTIMATE_TYRE_NAMES = TYRE_NAMES + ("slip_ratio_rear", "slip_ratio_rear_wheel", "Ffx")
# horizon/slip_angles (std_msgs/Float64MultiArray): the label of its second dimension
SLIP_FIELDS = "t_s,slip_angle_front_rad,slip_angle_rear_rad"
