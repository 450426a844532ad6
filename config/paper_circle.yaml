# The paper's experiment (Nayl et al., MED 2012, §IV, Figs. 5-7), lockstep simulation.
# Vehicle l_f 0.6 m, l_r 0.8 m, v 2 m/s; N_p 10, N_c 5, T_s 0.2 s; gamma in [-0.785, 0.785];
# error bounds 0.2; slip sets |beta| in [0, 0.02], (0.02, 0.04], (0.04, 0.09]; the closed circle
# of Fig. 5; the "harsh switching" slip of Fig. 7 (beta = alpha stepping every 50 s through
# 0.01, 0.03, 0.07, 0.03, 0.01, 0.07, 0.01, 0.03). Every value not set here is the node's
# default (config/<node>.yaml). Used by: bringup, the report, .ci/ros2_run_check.py (with
# realtime.yaml on top), and `ros2 run lhd_smpc <node> --ros-args --params-file` per node.
/**:
  ros__parameters:
    use_sim_time: true           # the simulator's /clock; kinematic_sim itself sets false
    # Shared by the nodes, written once: the vehicle (simulated and modelled alike) and the loop.
    l_f: 0.6                     # front body length [m]
    l_r: 0.8                     # rear body length [m]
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
    duration: 400.0              # [s] of simulated time, as the paper's figures
    laps: 0.0
    progress_period: 50.0        # [s]

/**/path_planner:
  ros__parameters:
    path.type: circle
    path.center: [11.0, -3.0]    # [m]
    path.radius: 10.0            # [m]
    path.direction: ccw
    frame_id: odom

/**/kinematic_sim:
  ros__parameters:
    use_sim_time: false          # the simulator is the clock
    mode: lockstep
    publish_clock: true
    start_time: 0.0              # [s]: stamps are the scenario time
    initial:
      x: 11.0                    # on the path's start point, heading along it [m]
      y: -13.0
      yaw: 0.0
      articulation: 0.0          # not the steady articulation: the loop has a transient
    slip:
      type: piecewise_time
      alpha_equal: true          # the paper's assumption alpha = beta
      times: [0.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0, 350.0]
      beta: [0.01, 0.03, 0.07, 0.03, 0.01, 0.07, 0.01, 0.03]
    noise:                       # localisation and encoder noise (the EKF's R matches it)
      position_std: 0.02         # [m]
      heading_std: 0.005         # [rad]
      articulation_std: 0.002    # [rad]
    seed: 7

/**/slip_estimator:
  ros__parameters:
    sync_tolerance: 0.0          # lockstep: odom and joint_states carry one stamp

/**/tracking_error:
  ros__parameters:
    definition: slip_aware
    wait_for_slip: true          # lockstep: use the slip estimate of the same stamp
    sync_tolerance: 0.0

/**/switching_mpc:
  ros__parameters:
    controller: mpc
    model: slip_aware
    error_definition: slip_aware
    trigger: input               # lockstep: answer each tracking_error
    wait_for_slip: true
    sync_tolerance: 0.0
    control_horizon: 5           # N_c
    error_bounds: [0.2, 0.2, 0.2]
    switching: true
    slip_set_bounds: [0.02, 0.04, 0.09]
