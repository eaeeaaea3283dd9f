# Kyosho dNano with the thesis' own noise model (eq. 3.11 process noise); otherwise as dnano.yaml.
# ROS 2 params-file layout, so that `--ros-args --params-file config/dnano.yaml` and the offline
# tools read the same file. Units are SI and in each key's name. docs/parameters.md says where
# every number comes from. Car figures: alexliniger/MPCC model.json (Apache-2.0,
# (C) 2018 ETH Zurich, K. Kuchera, A. Liniger), see orca_estimator/data/orca_mpcc/README.md.
/**:
  ros__parameters:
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
    limits:
      duty_min: -0.1
      duty_max: 1.0
      steering_max_rad: 0.35
      duty_time_constant_s: 0.0     # actuator lags: none on the rig
      steering_time_constant_s: 0.0
    noise:
      # Q: thesis eq. 3.11 (per 0.01 s step)
      q_px_m2: 0.0008e-3
      q_vx_m2_s2: 0.0800e-3
      q_py_m2: 0.0008e-3
      q_vy_m2_s2: 0.0800e-3
      q_yaw_rad2: 0.0450e-3
      q_yaw_rate_rad2_s2: 0.3200e-3
      # R: thesis eqs. 3.12, 3.13; yaw chosen (eq. 3.14 is cut off in the scan)
      r_px_m2: 2.05e-8
      r_py_m2: 5.3e-8
      r_yaw_rad2: 4.1e-5
      camera_noise_tau_s: 0.0   # R fixed, as the thesis has it
      baseline_sigma_accel_mps2: 3.0
      baseline_sigma_yaw_accel_rad_s2: 30.0
    filter:
      ts_s: 0.01
      substeps: 1
      low_speed_vx_min_mps: 0.3
      init_std_vx_mps: 1.0
      init_std_vy_mps: 0.3
      init_std_yaw_rate_rad_s: 2.0
      gate_chi2: 0.0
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
