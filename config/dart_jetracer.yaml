# DART JetRacer Pro (1:10, four-wheel drive, TU Delft's Vicon hall): a params file for a car that
# is not the dNano. Copy it for a new car and follow docs/new_car.md. Geometry, marker and the
# motor's form: as DART publishes them (github.com/Lorenzo-Lyons/DART, MIT licence, (c) 2024
# Lorenzo Lyons; ../shared/data/dart/README.md). Tyres, motor gains, delay and noise: see the
# comments; docs/real_data.md has how they were found and what they give.
/**:
  ros__parameters:
    # estimator_node (read only: cars, pose_type, command_type, qos_reliability)
    cars: [""]                    # one car in the node's namespace; e.g. [car1, car2] for two
    pose_type: PoseStamped        # or PoseWithCovarianceStamped
    command_type: JointState      # or Float64MultiArray ([D, delta])
    qos_reliability: best_effort  # subscriptions: best_effort matches any publisher
    frame_id: track
    child_frame_id: base_link
    camera_timeout_s: 0.25        # blind longer, the chord restart beats predicting (bench/starved_node.py)
    command_timeout_s: 0.3       # the car-side stream logs commands at ~10 Hz
    actuation_delay_s: 0.045  # the EKF's best on the tuning run; orca_identify's fit: 0.06
                              # (docs/real_data.md, "The servo's lag")
    command_time_uncertainty_s: 0.05   # the log samples the commands at 10 Hz: each change is
                                       # known to +-50 ms (docs/real_data.md)
    time_jump_back_s: 1.0
    nis_reset_threshold: 50.0
    diagnostics_period_s: 1.0
    max_input_lag_s: 0.05         # shed input that waited longer in the node's queues
    input_queue_depth: 10
    history_s: 0.1                # late measurements within this of the newest: inserted, re-run
    camera_latency_s: 0.0         # stamps are capture times (the rig's camera); else its latency
    publish_time: measurement     # or now: the state predicted to the node's clock
    horizon_steps: 10             # horizon/path and horizon/slip_angles: 10 x Ts = 100 ms
    horizon_bias_tau_s: 1.0       # the horizon's own one-step error, averaged (chosen on the
                                  # tuning run: docs/real_data.md)
    horizon_blend_tau_s: 2.0      # its poses blended with constant turn rate by their errors
                                  # over 2 s (chosen on the tuning run: docs/real_data.md)
    wheel_joint_names: [rear_left_wheel_joint, rear_right_wheel_joint]
    vehicle:
      mass_kg: 1.58
      inertia_z_kg_m2: 5.432e-3   # orca_identify --fit-inertia, with the Fiala tyres (the prior: DART's box m (l^2 + w^2) / 12, 4.806e-3)
      lf_m: 0.08049                # l = 0.1735, loads 0.847 kg front, 0.733 kg rear
      lr_m: 0.09301
    tyres:
      # Fiala's law: the curves measured on this car bend gradually towards the limit
      # (docs/real_data.md, "The tyres' curve"). orca_identify --fit-delay --fit-lag
      # --fit-inertia --fit-trim on car_1_2024-09-16_10_02_28; the first prior: the curves by
      # inverse dynamics, 54, 82, 7.0, 4.9
      cornering_stiffness_front_n_per_rad: 52.82
      cornering_stiffness_rear_n_per_rad: 69.19
      saturation_force_front_n: 6.800
      saturation_force_rear_n: 5.354
      lateral_force_law: fiala
      rear_force_degradation: true
      friction_ellipse_ratio_max: 0.99
    motor:
      # DART's fit: Fx = (25.358 - 4.8153 vx)(tau - 0.16378) for tau above 0.16378, rolling
      # resistance 1.266 tanh(7.67 vx) + 0.7393 vx; the drive split by the axle loads.
      # CM0 identified (C0, C1: not identified, the runs never coast; DART's kept)
      cm0_n: 24.21
      c0_n: 1.266
      c1_n_s_per_m: 0.7393
      frx_max_n: 10.8      # mu ~0.7 of the weight
      c0_ramp_speed_mps: 0.15
      cm1_n_s_per_m: 4.8153
      duty_deadzone: 0.16378
      drive_share_front: 0.536
    marker:
      # Vicon marker 0.115 m ahead of the rear axle (0.022 m ahead of the CoG), 0.01 m right
      x_m: 0.02199
      y_m: -0.01
      yaw_offset_rad: 0.00769   # the car's yaw = the Vicon yaw + this
      # The marker rings at about 16 Hz (0.2 mm, 1 mrad): coloured camera noise, filtered as
      # such. orca_identify on car_1_2024-09-16_10_02_28 (the other runs: 15.6 to 17.6 Hz,
      # 0.14 to 0.21 mm, 1.0 to 1.3 mrad); docs/real_data.md
      wobble_std_m: 2.08e-4
      wobble_std_rad: 1.06e-3
      wobble_frequency_hz: 15.6
      wobble_damping: 0.11
    limits:
      duty_min: 0.0
      duty_max: 1.0
      steering_max_rad: 0.52    # DART's curve at s = +-1
      steering_offset_rad: 0.0080    # the servo's trim, 0.5 deg left (orca_identify --fit-trim)
      duty_time_constant_s: 0.0     # DART's 0.084 s as the prior; orca_identify --fit-lag: 0
      steering_time_constant_s: 0.04  # the servo's lag (orca_identify --fit-lag, with the delay)
    noise:
      # Vicon: 0.1 mm and 1 mrad white (residuals about a 7-frame smoothing of the poses; the
      # marker's ringing is its own states, marker.wobble_*); Q small:
      # the kinematic mode's white-noise accelerations below carry what the model misses.
      # Chosen on car_1_2024-09-16_10_02_28 only, with the IMM below (bench/real_data.py scores
      # the other runs).
      q_px_m2: 1.0e-8
      q_vx_m2_s2: 1.0e-4
      q_py_m2: 1.0e-8
      q_vy_m2_s2: 1.0e-4
      q_yaw_rad2: 1.0e-7
      q_yaw_rate_rad2_s2: 1.0e-2
      r_px_m2: 1.0e-8
      r_py_m2: 1.0e-8
      r_yaw_rad2: 1.0e-6   # 1 mrad white; the 16 Hz ringing: marker.wobble_std_rad
      # R is the floor: raised per axis where the camera is noisier than the above (another
      # day, a place on the track fewer cameras see), from its frames' third differences
      # averaged over 1 s (filters/adaptive_r.py; docs/real_data.md)
      camera_noise_tau_s: 1.0
      camera_noise_max_scale: 100.0
      baseline_sigma_accel_mps2: 3.0
      baseline_sigma_yaw_accel_rad_s2: 30.0
      # What the model gets wrong for longer than a frame (a yaw moment, a lateral force the
      # tyre curves miss) as states, so that Q stays the white part: chosen on
      # car_1_2024-09-16_10_02_28 only (docs/real_data.md)
      disturbance_accel_x_std_mps2: 0.5
      disturbance_accel_y_std_mps2: 0.5
      disturbance_yaw_accel_std_rad_s2: 5.0
      disturbance_tau_s: 0.5
    filter:
      ts_s: 0.01
      substeps: 1
      trapezoid_kinematics: true    # Px, Py, psi by the trapezoid rule: yaw rate 2 % better here
      low_speed_vx_min_mps: 0.3
      init_std_vx_mps: 1.0
      init_std_vy_mps: 0.3
      init_std_yaw_rate_rad_s: 2.0
      gate_chi2: 40.0          # NIS of clean frames stays below 26 in every scenario
      gate_max_consecutive: 5
      gate_fault_max_consecutive: 20  # the tracker's yaw flipped: frames waited out
      gate_continue_accel_mps2: 20.0  # IMM: a frame moving on from the last two within these: motion
      gate_continue_yaw_accel_rad_s2: 200.0
      imm_enabled: true        # the model is a prior until identified: blend with a kinematic EKF
      imm_switch_probability: 0.02
      imm_dynamic_prior: 0.5
      imm_sigma_accel_x_mps2: 0.5   # chosen on the tuning run (docs/real_data.md)
      imm_sigma_accel_y_mps2: 0.25  # lateral, apart (tools/tune_real_noise.py --keys ...)
      imm_sigma_yaw_accel_rad_s2: 2.0
      imm_adaptive_tau_s: 0.1  # ...raised where its camera NIS says it lags a slide: 10 frames,
                               # well within a slide's onset (about 0.25 s); docs/real_data.md
      max_speed_mps: 15.0      # sanity bounds: beyond them the filter has diverged and restarts
      max_yaw_rate_rad_s: 40.0
    sensors:
      # The on-car sensor PCB through bridge_node (imu/data_raw, wheel_speeds). Off: the thesis'
      # camera-only EKF exactly. docs/fusion.md has the model; bench/accuracy.py the figures.
      imu_enabled: false
      gyro_noise_rad_s: 0.1        # the gyro against the poses' yaw rate: 0.08 to 0.13 RMS
      gyro_scale: 1.027   # orca_identify: gyro against the camera's yaw rate
      accel_noise_mps2: 1.0            # white noise 0.3 plus the force model's error
      accel_disturbance_std_mps2: 0.5
      accel_disturbance_tau_s: 0.5
      accel_max_velocity_std_mps: 0.2
      imu_trapezoid_kinematics: true   # with the IMU, Euler's yaw lag is the largest error left
      imu_q_vx_m2_s2: 5.0e-6
      imu_q_vy_m2_s2: 1.5e-5
      imu_q_yaw_rad2: 1.0e-7           # the camera yaw (1 mrad) holds the yaw: r follows it
      gyro_bias_init_std_rad_s: 0.1
      accel_bias_init_std_mps2: 0.5
      gyro_bias_walk_rad_s_sqrt_s: 1.0e-3
      accel_bias_walk_mps2_sqrt_s: 1.0e-2
      wheel_enabled: false
      wheel_radius_m: 0.0322   # orca_identify (config/csv_dart.yaml writes 0.0325)
      wheel_slip_stiffness_n: 150.0   # ~10x the weight: a rubber tyre's longitudinal stiffness
      wheel_noise_rad_s: 2.0        # 0.065 m/s: the encoder against the camera, 0.03 to 0.16 RMS
      slip_ratio_smoothing: 0.3
      wheel_max_slip_ratio: 0.3     # beyond: wheelspin, a locked wheel or a dead encoder: refused
      gate_chi2: 1000.0        # a spike of the IMU or encoder: refused (clean samples: below 260)
