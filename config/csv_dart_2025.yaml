# Column map of DART's 2025 logs (github.com/Lorenzo-Lyons/DART, System_identification/Data/83_*,
# MIT licence, (c) 2024 Lorenzo Lyons) for `orca_import_csv`: the PC logged the commands with
# the Vicon poses, on one clock, and there is no car-side stream (no IMU, no encoder). With no
# car.time, each row's commands are stamped with its frame's stamp.
camera:
  time: vicon time        # seconds from the log's start; the importer gives the bag an epoch
  x: vicon x
  y: vicon y
  yaw: vicon yaw
  rate_hz: 100.0          # the MPCC logs; the others are resampled to 20 Hz: the importer
                         # takes a log's own rate where it is more than 10 % off, and says so
  frame_id: track
car:
  duty: throttle          # 0..1 -> D
  enable: safety_value    # the dead-man switch: D = 0 while it reads 0
  steering: steering      # -1..1 -> delta [rad]
steering_map:
  # the 2024 car's servo curve (config/csv_dart.yaml); check it for the car you log
  kind: dart_tanh
  a: 1.39293
  b: 0.36576
  c: -0.027004
  d: 0.51479
  e: 1.02304
