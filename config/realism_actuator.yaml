# Realism case: a hydraulic articulation (lag tau 0.3 s after a 0.1 s dead time, Autoware's
# steering model is 0.3 s / 0.24 s). Load after a scenario file, e.g.
#   --params-file paper_circle.yaml --params-file realism_actuator.yaml
# The controller is told the actuator (switching_mpc actuator_*); leave those out to see the
# paper's controller on this plant.
/**/kinematic_sim:
  ros__parameters:
    actuator_time_constant: 0.3  # [s]
    actuator_delay: 0.1          # [s]

/**/switching_mpc:
  ros__parameters:
    actuator_time_constant: 0.3  # [s]
    actuator_delay: 0.1          # [s]
