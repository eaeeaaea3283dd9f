# Column map of the DART rig's motion-capture CSV logs (TU Delft, github.com/Lorenzo-Lyons/DART,
# MIT licence, (c) 2024 Lorenzo Lyons) for `orca_import_csv`. Copy and edit it for another log.
camera:
  time: vicon time        # receive time on the PC [s]; stamps are rebuilt on the frame grid
  x: vicon x              # the marker, not the CoG: the params file's marker section moves it
  y: vicon y
  yaw: vicon yaw
  rate_hz: 100.0
  frame_id: track
car:
  time: elapsed time sensors   # the car's clock [s]; 0 before its stream starts
  gyro_z: W (IMU)
  accel_x: acc x (IMU)
  accel_y: acc y (IMU)
  accel_includes_gravity: false  # gravity removed on the car: the importer adds it back (REP-145)
  wheel_speed_mps: vel encoder   # written as rad/s of a wheel of wheel_radius_m
  wheel_radius_m: 0.0325         # must equal sensors.wheel_radius_m of the car's params file
  duty: throttle                 # 0..1 -> D
  duty_scale: 1.0
  enable: safety_value           # the operator's dead-man switch: D = 0 while it reads 0
                                 # (below enable_threshold, 0.5), whatever the throttle column says
  steering: steering             # -1..1 -> delta [rad] through steering_map
steering_map:
  # DART's fitted servo curve: w = (tanh(30 (s + c)) + 1) / 2,
  # delta = w b tanh(a (s + c)) + (1 - w) d tanh(e (s + c))
  kind: dart_tanh
  a: 1.39293
  b: 0.36576
  c: -0.027004
  d: 0.51479
  e: 1.02304
