# A second scenario, to show the package is not tuned to one circle: a figure eight (curvature
# from +0.06 through 0 to -0.06 1/m, a crossing the projection must not jump at), a slip ramp
# that climbs through all three slip sets and back, the rear slipping half as much as the front
# (alpha = beta / 2: the paper's alpha = beta assumption does not hold), and sensor noise.
# Lockstep, like paper_circle.yaml; every value not set here is the node's default.
/**:
  ros__parameters:
    use_sim_time: true
    # Shared by the nodes, written once (the paper's vehicle and loop).
    l_f: 0.6                     # [m]
    l_r: 0.8                     # [m]
    gamma_min: -0.785            # [rad]
    gamma_max: 0.785             # [rad]
    gamma_rate_max: 0.5          # [rad/s]
    speed: 2.0                   # [m/s]
    control_period: 0.2          # T_s [s]
    prediction_horizon: 10       # N_p
    pose_source: gated           # tracking_error and pure pursuit: one fix per period, the fix
                                 # unless the EKF gated it out (the filtered pose lags a slip
                                 # step; realtime.yaml: filtered)

/**/bringup:
  ros__parameters:
    duration: 300.0              # [s]
    laps: 0.0
    progress_period: 50.0        # [s]

/**/path_planner:
  ros__parameters:
    path.type: figure_eight
    path.center: [0.0, 0.0]      # [m]
    path.half_length: 15.0       # [m] along x
    path.half_width: 8.0         # [m] along y
    frame_id: odom

/**/kinematic_sim:
  ros__parameters:
    use_sim_time: false
    mode: lockstep
    publish_clock: true
    start_time: 0.0
    initial:                     # the crossing at the center, heading along the path
      x: 0.0
      y: 0.0
      yaw: 0.8176                # atan2(2 * 8, 15) [rad]
      articulation: 0.0
    slip:                        # a staircase ramp up through the three sets and down again
      type: piecewise_time
      alpha_equal: false
      times: [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0, 210.0, 240.0, 270.0]
      beta: [0.0, 0.015, 0.03, 0.045, 0.06, 0.075, 0.06, 0.04, 0.02, 0.005]
      alpha: [0.0, 0.0075, 0.015, 0.0225, 0.03, 0.0375, 0.03, 0.02, 0.01, 0.0025]
    noise:
      position_std: 0.03         # [m]
      heading_std: 0.005         # [rad]
      articulation_std: 0.003    # [rad]
    seed: 11

/**/slip_estimator:
  ros__parameters:
    position_std: 0.03           # the filter knows the sensors: [m]
    articulation_std: 0.003      # [rad]
    sync_tolerance: 0.0

/**/tracking_error:
  ros__parameters:
    wait_for_slip: true
    sync_tolerance: 0.0

/**/switching_mpc:
  ros__parameters:
    trigger: input
    wait_for_slip: true
    sync_tolerance: 0.0
