# An LHD cycle, lockstep simulation (issue 17): forward through two bends to the draw point
# (40, 30), reverse out with the bucket full to the cusp (22, 42), forward to the dump (2, 24).
# The route (config/lhd_cycle_route.csv, waypoints with a direction each) is smoothed within the
# articulation limits by path_planner and published as poses in travel order with the vehicle
# heading (Nav2/Autoware). The plant's speed is a time profile: ramps at 0.5 m/s^2, 2 m/s
# forward, 1.5 m/s in reverse, 5 s standing at each cusp, timed to the smoothed segment lengths
# (59.69, 24.84, 32.85 m; lhd_smpc.speed.cycle_profile). Slip 0.02 then 0.04 rad, 0.02 m
# position noise. The route file path is relative: path_planner looks for it in the current
# directory, then in the package's share directory (setup.py installs config/ there), so both
#   python -m lhd_smpc.tools.report --config config/lhd_cycle.yaml --output output/lhd_cycle
# (from the repository root) and, under a colcon install, from anywhere
#   ros2 run lhd_smpc path_planner --ros-args --params-file \
#     $(ros2 pkg prefix lhd_smpc)/share/lhd_smpc/config/lhd_cycle.yaml
# find it.
/**:
  ros__parameters:
    use_sim_time: true
    # Shared by the nodes, written once: the vehicle (simulated and modelled alike) and the loop.
    l_f: 0.6                     # front body length [m]
    l_r: 0.8                     # rear body length [m]
    gamma_min: -0.785            # [rad]
    gamma_max: 0.785             # [rad]
    gamma_rate_max: 0.5          # [rad/s]
    speed: 2.0                   # [m/s]: the MPC's first QPs; the plant drives speed_profile
    control_period: 0.2          # T_s [s]
    prediction_horizon: 10       # N_p

/**/bringup:
  ros__parameters:
    duration: 92.0               # [s]: the cycle and 2 s at the dump
    laps: 0.0
    progress_period: 20.0        # [s]

/**/path_planner:
  ros__parameters:
    path.type: route
    path.route_file: config/lhd_cycle_route.csv
    frame_id: odom

/**/kinematic_sim:
  ros__parameters:
    use_sim_time: false
    mode: lockstep
    publish_clock: true
    start_time: 0.0
    speed_profile:
      type: time
      breaks: [0.0, 1.0, 5.0, 30.845, 34.845, 39.845, 42.845, 56.408, 59.408, 64.408, 68.408,
               80.831, 84.831, 89.831]
      values: [0.0, 0.0, 2.0, 2.0, 0.0, 0.0, -1.5, -1.5, 0.0, 0.0, 2.0, 2.0, 0.0, 0.0]
    initial:
      x: 0.0                     # at the start of the route, heading along it
      y: 0.0
      yaw: 0.0
      articulation: 0.0
    slip:
      type: piecewise_time
      alpha_equal: true
      times: [0.0, 40.0]
      beta: [0.02, 0.04]
    noise:
      position_std: 0.02         # [m]
      heading_std: 0.005         # [rad]
      articulation_std: 0.002    # [rad]
    seed: 7

/**/slip_estimator:
  ros__parameters:
    sync_tolerance: 0.0

/**/tracking_error:
  ros__parameters:
    definition: slip_aware
    wait_for_slip: true
    sync_tolerance: 0.0

/**/switching_mpc:
  ros__parameters:
    speed_range: [-1.5, 2.0]     # the cycle's speeds: their QPs set up at configure [m/s]
    controller: mpc
    model: slip_aware
    error_definition: slip_aware
    trigger: input
    wait_for_slip: true
    sync_tolerance: 0.0
    control_horizon: 5
