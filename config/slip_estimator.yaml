# slip_estimator defaults (doc/nodes/slip_estimator.md): the slip EKF tuned for the paper plant
# (l_f 0.6 m, l_r 0.8 m) and the localisation / encoder noise of paper_circle.yaml.
# The quantities the nodes share (l_f, l_r, gamma_*, speed, control_period, prediction_horizon,
# pose_source) are not here: a scenario writes them once in its /** block (config/paper_circle.yaml).
slip_estimator:
  ros__parameters:
    autostart: true              # configure and activate at start (false: a lifecycle manager does)
    # measurement noise (standard deviations)
    position_std: 0.02                # [m]
    heading_std: 0.005                # [rad]
    articulation_std: 0.002           # [rad]
    # process noise densities
    position_process_noise: 0.002     # [m/sqrt(s)]
    heading_process_noise: 0.0005     # [rad/sqrt(s)]
    articulation_process_noise: 0.002 # [rad/sqrt(s)]
    slip_process_noise: 0.002         # [rad/sqrt(s)] slow drift of the slip
    # slip steps: a bank of change hypotheses
    slip_jump_std: 0.05               # [rad] size of a step
    change_rate: 0.02                 # [1/s] prior rate of steps; 0.0: no step detection
    change_interval: 0.04             # [s] between two hypotheses (at most one per measurement)
    change_window: 2.0                # [s] a new-step hypothesis is dropped at this age (an
                                      # alternative onset at twice this age)
    change_probability: 0.9           # [-] a step this probable is taken over
    change_trigger: 0.0               # [sqrt(s)] 0.0: the bank runs always; above: only when a
                                      # CUSUM test on the innovations exceeds it (replayed)
    # initialisation and robustness
    initial_alpha: 0.0                # [rad]
    initial_beta: 0.0                 # [rad]
    initial_slip_std: 0.05            # [rad]
    min_speed: 0.1                    # [m/s] below: slip unobservable, frozen
    gate_probability: 0.9999          # [-] chi-square gate, 4 dof; 1.0: no gate
    gate_timeout: 2.0                 # [s] everything gated out this long: pose re-initialised
    max_interval: 1.0                 # [s] a longer gap re-initialises the pose
    max_substep: 0.1                  # [s] Runge-Kutta step of the prediction
    slip_model: independent           # independent | tied (alpha = beta, the paper)
    input_timing: interval_end        # interval_end | interval_start
    # node
    sync_tolerance: 0.05              # [s] 0.0 in lockstep configs
    restart_timeout: 1.0              # [s]
    input_timeout: 1.0                # [s] odom / joint_states silence -> ERROR
    joint_name: articulation_joint
    queue_size: 10                    # >= kinematic_sim measurements_per_command
