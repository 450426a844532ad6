# kinematic_sim defaults (doc/nodes/kinematic_sim.md): the paper plant (l_f 0.6 m, l_r 0.8 m,
# v 2 m/s) in lockstep, with the Fig. 7 "harsh switching" slip (alpha = beta) and no noise.
# The quantities the nodes share (l_f, l_r, gamma_*, speed, control_period, prediction_horizon,
# pose_source) are not here: a scenario writes them once in its /** block (config/paper_circle.yaml).
kinematic_sim:
  ros__parameters:
    autostart: true              # configure and activate at start (false: a lifecycle manager does)
    mode: lockstep
    measurements_per_command: 1
    integration_step: 0.01
    publish_rate: 50.0
    command_timeout: 0.5
    resend_period: 1.0
    publish_clock: false
    start_time: -1.0
    odom_frame: odom
    base_frame: base_link
    joint_name: articulation_joint
    speed_profile:               # the plant's signed speed; constant: the shared speed
      type: constant             # constant | time | distance
      breaks: [0.0]              # time [s] or travelled distance [m] of each value
      values: [2.0]              # signed speed at each break [m/s]
      creep: 0.1                 # distance profile: least |v| before the last break [m/s]
      stand: 0.0                 # distance profile: standing time at a break of speed 0 [s]
    initial:
      x: 0.0
      y: 0.0
      yaw: 0.0
      articulation: 0.0
    slip:
      type: piecewise_time
      beta: [0.01, 0.03, 0.07, 0.03, 0.01, 0.07, 0.01, 0.03]
      alpha_equal: true
      alpha: [0.0]
      times: [0.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0, 350.0]
      distances: [0.0]
      boxes: [0.0, 0.0, 0.0, 0.0]
      background_beta: 0.0
      background_alpha: 0.0
      sigma: 0.005
      time_constant: 0.0
      step: 1.0
      limits: [-0.09, 0.09]
    noise:
      position_std: 0.0
      heading_std: 0.0
      articulation_std: 0.0
    seed: 0
    actuator_time_constant: 0.0  # [s] 0: the paper's ideal articulation actuator
    actuator_delay: 0.0          # [s]
    localization:                # all off: every measurement at once and unchanged
      latency: 0.0               # [s]
      glitch_offset: [0.0, 0.0]  # [m]
      glitch_start: 0.0          # [s]
      glitch_duration: 0.0       # [s]
      dropout_probability: 0.0
      outlier_probability: 0.0
      outlier_size: 0.0          # [m]
