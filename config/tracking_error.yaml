# tracking_error defaults (deployed, real time). The lockstep simulation configs set
# wait_for_slip: true and sync_tolerance: 0.0.
# The quantities the nodes share (l_f, l_r, gamma_*, speed, control_period, prediction_horizon,
# pose_source) are not here: a scenario writes them once in its /** block (config/paper_circle.yaml).
tracking_error:
  ros__parameters:
    autostart: true              # configure and activate at start (false: a lifecycle manager does)
    definition: slip_aware       # slip_aware (e_h = theta_f + beta_hat - theta_p) | paper
    preview_speed: 2.0           # preview speed while stopped [m/s]
    min_speed: 0.05              # |v| below this counts as stopped [m/s]
    wait_for_slip: false         # fire only with a slip_estimate of the odometry stamp
    sync_tolerance: 0.05         # [s]
    input_timeout: 1.0           # odom / joint_states silence -> ERROR [s]
    slip_timeout: 1.0            # slip_estimate this far behind the odometry -> ERROR [s]
    window_behind: 2.0           # projection window behind the progress [m]
    window_ahead: 6.0            # projection window ahead of the progress [m]
    lost_distance: 3.0           # beyond this from the path: full search and WARN [m]
    branch_margin: 1.0           # full search: branches this near told apart by heading [m]
    closed: auto                 # auto (last pose at/near the first) | true | false
    closed_tolerance: 1.0        # closed: auto, last pose this near the first -> loop [m]
    cusp_tolerance: 0.3          # stopped this near a cusp -> next segment [m]
    joint_name: articulation_joint
