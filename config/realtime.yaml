# Overlay for real time (`bringup --realtime`, and the five nodes one process each):
# the simulator integrates on a timer at 50 Hz, the MPC steps once per T_s on the arrival of the
# inputs of a control instant (with a watchdog on its clock), everyone on the wall clock, inputs
# synchronised within 50 ms. Load it after the scenario file:
#   --ros-args --params-file paper_circle.yaml --params-file realtime.yaml
/**:
  ros__parameters:
    use_sim_time: false
    pose_source: filtered        # 50 Hz odometry: the EKF's filtered pose (both controllers)

/**/kinematic_sim:
  ros__parameters:
    mode: realtime
    publish_clock: false
    start_time: -1.0
    publish_rate: 50.0           # [Hz]

/**/slip_estimator:
  ros__parameters:
    sync_tolerance: 0.05         # [s]

/**/tracking_error:
  ros__parameters:
    wait_for_slip: false
    sync_tolerance: 0.05         # [s]

/**/switching_mpc:
  ros__parameters:
    trigger: event               # on the inputs of each control instant, now the node clock
    watchdog_margin: 0.05        # [s] none for control_period + this: a step as the timer's
    wait_for_slip: false
    sync_tolerance: 0.05         # [s]
