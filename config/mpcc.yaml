# mpc_node: the model predictive contouring controller (orca_estimator/control/mpcc.py).
#   ros2 run orca_estimator mpc_node --ros-args --params-file config/mpcc.yaml
# Every mpc.* key is a field of MpccConfig (validated at start); docs/mpc.md explains them.
mpc_node:
  ros__parameters:
    model_params_file: ""        # the car's estimator params (model, tyres, motor); "": config/dnano.yaml
    state_timeout_s: 0.1         # a state older than this (or NaN) gets the neutral command [s]
    actuation_delay_s: 0.002     # from publishing a command to it acting on the car [s]
    restart_jump_m: 0.3          # a state this far from the last one predicted: the estimator restarted [m]
    diagnostics_period_s: 1.0
    mpc.horizon_steps: 30
    mpc.ts_s: 0.02
    mpc.substeps: 1
    mpc.q_contour: 200.0
    mpc.q_lag: 500.0
    mpc.q_progress: 200.0
    mpc.r_duty_rate: 0.05
    mpc.r_steering_rate: 20.0
    mpc.r_progress_rate: 0.01
    mpc.q_slack: 100000.0
    mpc.l_slack: 5000.0
    mpc.q_slip_slack: 1000.0
    mpc.car_half_width_m: 0.015
    mpc.margin_m: 0.02
    mpc.duty_min: -0.1
    mpc.duty_max: 1.0
    mpc.steering_max_rad: 0.35
    mpc.progress_speed_max_mps: 4.0
    mpc.duty_rate_max_per_s: 15.0
    mpc.steering_rate_max_rad_s: 15.0
    mpc.slip_angle_margin: 0.8
    mpc.max_iter: 400
    mpc.sqp_iterations_cold: 3
    mpc.failures_before_neutral: 3
    mpc.solve_budget_share: 0.5  # a late machine: a solve may take this share of the time between solves
    mpc.max_solve_interval: 3    # solve at least every 3 periods, playing the plan's inputs between
    mpc.caution_per_period: 0.15 # share of the tyres' range given up per period of loop delay
    mpc.caution_min: 0.6
    mpc.recovery_enabled: true       # a lost car (a spin, a stall, off the line): the track driver brings it back
    mpc.recovery_slow_mps: 0.3       # slower than this for recovery_slow_for_s while the MPC drives: a stall
    mpc.recovery_slow_for_s: 0.4
    mpc.recovery_heading_rad: 1.6    # heading this far from the track's (about 90 deg): lost
    mpc.recovery_exit_speed_mps: 0.6 # handed back to the MPC once this fast,
    mpc.recovery_exit_heading_rad: 0.3  # this close to the track's heading,
    mpc.recovery_exit_lateral_share: 0.6  # and this close to the line (share of the half width)
    mpc.recovery_speed_mps: 0.8      # the track driver's top speed while recovering
