# Realism case: the localisation delivers each state 0.15 s late, with its true stamp, as
# odometry at 50 Hz (real time only: load realtime.yaml too, or use lhd_smpc.scenario).
#   --params-file paper_circle.yaml --params-file realtime.yaml --params-file realism_latency.yaml
/**/kinematic_sim:
  ros__parameters:
    localization:
      latency: 0.15              # [s]
