# switching_mpc defaults (real time: trigger timer; realtime.yaml deploys trigger event). The
# lockstep simulation configs set trigger: input, wait_for_slip: true and sync_tolerance: 0.0.
# The quantities the nodes share (l_f, l_r, gamma_*, speed, control_period, prediction_horizon,
# pose_source) are not here: a scenario writes them once in its /** block (config/paper_circle.yaml).
switching_mpc:
  ros__parameters:
    autostart: true              # configure and activate at start (false: a lifecycle manager does)
    controller: mpc              # mpc | pure_pursuit (geometric baseline)
    model: slip_aware            # slip_aware | paper (eqs. 20-21 as printed)
    error_definition: slip_aware # heading error of tracking_error: slip_aware (course) | paper (body)
    trigger: timer               # timer (every control_period) | input (lockstep) | event
    watchdog_margin: 0.05        # [s] event: a step as the timer's after control_period + this
    control_horizon: 5           # N_c [steps], <= N_p
    q_weights: [10.0, 10.0, 1.0] # Q on [e_d, e_h, e_c] [1/m^2, 1/rad^2, m^2]
    r_weight: 1.0                # R on du [s^2/rad^2]
    n_weight: 0.1                # N on u - s [s^2/rad^2]
    error_bounds: [0.2, 0.2, 0.2]  # soft |e_d| [m], |e_h| [rad], |e_c| [1/m]
    slack_weight: 1000.0         # quadratic slack penalty
    slack_linear_weight: 100.0   # linear slack penalty
    linearization_curvature: 0.0 # kappa of the slip-aware linearisation [1/m]
    speed_tolerance: 0.1         # speed change that rebuilds the QPs [m/s]
    speed_range: [0.0, 0.0]      # speeds whose QPs are set up at configure [m/s]
    solver: daqp                 # daqp (dense active set, PyPI daqp) | osqp (ADMM)
    solver_tolerance: 1.0e-06    # OSQP eps_abs = eps_rel; DAQP primal tolerance
    max_iterations: 4000         # solver iteration limit
    switching: true              # false: mode 1 only (non-switching MPC)
    slip_set_bounds: [0.02, 0.04, 0.09]  # upper |beta_hat| of each set [rad]
    mode_alpha: [0.01, 0.03, 0.065]      # nominal rear slip per mode [rad]
    mode_beta: [0.01, 0.03, 0.065]       # nominal front slip per mode [rad]
    hysteresis: 0.005            # [rad]
    dwell_time: 1.0              # [s]
    lookahead: 2.0               # pure pursuit lookahead [m]
    pursuit_gain: 2.0            # pure pursuit articulation gain [1/s]
    wait_for_slip: false         # input trigger: also wait for the slip_estimate of the stamp
    sync_tolerance: 0.05         # [s]
    input_timeout: 1.0           # required input silence -> command 0.0, ERROR [s]
    slip_timeout: 1.0            # slip_estimate silence (once received) -> 0.0, ERROR [s]
    joint_name: articulation_joint
    queue_size: 10               # joint_states kept (>= kinematic_sim measurements_per_command)
    actuator_time_constant: 0.0  # articulation lag tau, a model state; 0: gamma_dot = u [s]
    actuator_delay: 0.0          # dead time, predicted through the commands sent [s]
    actuator_identification: true   # use the lag and dead time identified online, once identified
