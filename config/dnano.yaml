# Kyosho dNano on the ORCA track: the default parameters of orca_estimator.
# ROS 2 params-file layout, so that `--ros-args --params-file config/dnano.yaml` and the offline
# tools read the same file. Units are SI and in each key's name. docs/parameters.md says where
# every number comes from. Car figures: alexliniger/MPCC model.json (Apache-2.0,
# (C) 2018 ETH Zurich, K. Kuchera, A. Liniger), see orca_estimator/data/orca_mpcc/README.md.
/**:
  ros__parameters:
    # estimator_node (read only: cars, pose_type, command_type, qos_reliability)
    cars: [""]                    # one car in the node's namespace; e.g. [car1, car2] for two
    pose_type: PoseStamped        # or PoseWithCovarianceStamped
    command_type: JointState      # or Float64MultiArray ([D, delta])
    qos_reliability: best_effort  # subscriptions: best_effort matches any publisher
    frame_id: track
    child_frame_id: base_link
    camera_timeout_s: 0.5
    command_timeout_s: 0.1
    actuation_delay_s: 0.0
    time_jump_back_s: 1.0
    nis_reset_threshold: 50.0
    diagnostics_period_s: 1.0
    max_input_lag_s: 0.05         # shed input that waited longer in the node's queues
    input_queue_depth: 10
    history_s: 0.1                # late measurements within this of the newest: inserted, re-run
    camera_latency_s: 0.0         # stamps are capture times (the rig's camera); else its latency
    publish_time: measurement     # or now: the state predicted to the node's clock
    horizon_steps: 10             # horizon/path and horizon/slip_angles: 10 x Ts = 100 ms
    wheel_joint_names: [rear_left_wheel_joint, rear_right_wheel_joint]
    vehicle:
      mass_kg: 0.041
      inertia_z_kg_m2: 27.8e-6
      lf_m: 0.029
      lr_m: 0.033
    tyres:
      # least-squares fit of the linear-saturated curve to the ORCA Pacejka curves over the slip
      # angles the car sees when driving (tools/derive_params.py, docs/parameters.md)
      cornering_stiffness_front_n_per_rad: 0.5071
      cornering_stiffness_rear_n_per_rad: 0.6368
      saturation_force_front_n: 0.1564
      saturation_force_rear_n: 0.1513
      rear_force_degradation: true
      friction_ellipse_ratio_max: 0.99
    motor:
      # ORCA drivetrain expanded to first order about steady driving at 1.5 m/s
      cm0_n: 0.2052
      c0_n: 0.0301
      c1_n_s_per_m: 0.0150
      frx_max_n: 0.1833   # E_eps * Dr / E_long: the rear friction ellipse at zero lateral force
      c0_ramp_speed_mps: 0.05
      cm1_n_s_per_m: 0.0        # no back-EMF term (thesis eq. 3.4)
      duty_deadzone: 0.0
      drive_share_front: 0.0    # rear-wheel drive
    marker:
      # where the camera's marker sits relative to the CoG (car frame); the rig measures the CoG
      x_m: 0.0
      y_m: 0.0
      yaw_offset_rad: 0.0   # the car's yaw = the measured yaw + this
    limits:
      duty_min: -0.1
      duty_max: 1.0
      steering_max_rad: 0.35
      duty_time_constant_s: 0.0     # actuator lags: none on the rig
      steering_time_constant_s: 0.0
    noise:
      # Q from simulated truth (tools/tune_noise.py, tuning seeds 100-102, not the benchmark's):
      # the model's one-step error variance, times the factor (5) that makes the mean NEES ~6.
      # The thesis' eq. 3.11 is config/thesis.yaml.
      q_px_m2: 7.251e-08
      q_vx_m2_s2: 1.564e-05
      q_py_m2: 7.537e-08
      q_vy_m2_s2: 4.332e-05
      q_yaw_rad2: 6.137e-06
      q_yaw_rate_rad2_s2: 3.107e-02
      # R: thesis eqs. 3.12, 3.13; yaw chosen (eq. 3.14 is cut off in the scan)
      r_px_m2: 2.05e-8
      r_py_m2: 5.3e-8
      r_yaw_rad2: 4.1e-5
      # R is the floor: raised per axis where the camera is noisier than the above, from its
      # frames' third differences averaged over 1 s (filters/adaptive_r.py)
      camera_noise_tau_s: 1.0
      camera_noise_max_scale: 100.0
      baseline_sigma_accel_mps2: 3.0
      baseline_sigma_yaw_accel_rad_s2: 30.0
    filter:
      ts_s: 0.01
      substeps: 1
      trapezoid_kinematics: false   # true: Px, Py, psi by the trapezoid rule (docs/fusion.md)
      low_speed_vx_min_mps: 0.3
      init_std_vx_mps: 1.0
      init_std_vy_mps: 0.3
      init_std_yaw_rate_rad_s: 2.0
      gate_chi2: 40.0          # NIS of clean frames stays below 26 in every scenario
      gate_max_consecutive: 5
      gate_fault_max_consecutive: 20  # the tracker's yaw flipped: frames waited out
      gate_continue_accel_mps2: 20.0  # IMM: a frame moving on from the last two within these: motion
      gate_continue_yaw_accel_rad_s2: 200.0
      imm_enabled: false       # true: blend with a kinematic EKF where the model does not fit
      imm_switch_probability: 0.02
      imm_dynamic_prior: 0.5
      imm_sigma_accel_x_mps2: 3.0
      imm_sigma_accel_y_mps2: 3.0
      imm_sigma_yaw_accel_rad_s2: 30.0
      imm_adaptive_tau_s: 0.0       # > 0: the kinematic mode's lateral noise follows its NIS
      max_speed_mps: 15.0      # sanity bounds: beyond them the filter has diverged and restarts
      max_yaw_rate_rad_s: 40.0
    sensors:
      # The on-car sensor PCB through bridge_node (imu/data_raw, wheel_speeds). Off: the thesis'
      # camera-only EKF exactly. docs/fusion.md has the model; bench/accuracy.py the figures.
      imu_enabled: false
      gyro_noise_rad_s: 0.02
      gyro_scale: 1.0
      accel_noise_mps2: 1.0            # white noise 0.3 plus the force model's error
      accel_disturbance_std_mps2: 0.5
      accel_disturbance_tau_s: 0.5
      accel_max_velocity_std_mps: 0.2
      imu_trapezoid_kinematics: true   # with the IMU, Euler's yaw lag is the largest error left
      imu_q_vx_m2_s2: 5.0e-6
      imu_q_vy_m2_s2: 1.5e-5
      imu_q_yaw_rad2: 1.0e-6
      gyro_bias_init_std_rad_s: 0.1
      accel_bias_init_std_mps2: 0.5
      gyro_bias_walk_rad_s_sqrt_s: 1.0e-3
      accel_bias_walk_mps2_sqrt_s: 1.0e-2
      wheel_enabled: false
      wheel_radius_m: 0.0105
      wheel_slip_stiffness_n: 1.0
      wheel_noise_rad_s: 10.0
      slip_ratio_smoothing: 0.3
      wheel_max_slip_ratio: 0.3     # beyond: wheelspin, a locked wheel or a dead encoder: refused
      gate_chi2: 1000.0        # a spike of the IMU or encoder: refused (clean samples: below 260)
