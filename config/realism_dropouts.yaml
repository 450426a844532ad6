# Realism case: 10 % of the localisation fixes never arrive (real time only: load
# realtime.yaml too, or use lhd_smpc.scenario).
/**/kinematic_sim:
  ros__parameters:
    localization:
      dropout_probability: 0.1
