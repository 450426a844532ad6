# Realism case: the published position jumps 0.5 m sideways for 1 s at t = 30 s, then returns.
/**/kinematic_sim:
  ros__parameters:
    localization:
      glitch_offset: [0.0, 0.5]  # [m]
      glitch_start: 30.0         # [s]
      glitch_duration: 1.0       # [s]
