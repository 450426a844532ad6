# Realism case: 2 % of the localisation fixes jump 1 m in a random direction.
/**/kinematic_sim:
  ros__parameters:
    localization:
      outlier_probability: 0.02
      outlier_size: 1.0          # [m]
