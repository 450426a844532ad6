"""
Slip estimation: the slip EKF of Nayl et al. (MED 2012, §II.B, §III), one job per module.

- :mod:`~lhd_smpc.estimation.process`: the process model, the slip kinematics of eqs. 9, 10, 14
  as a discrete map with its exact Jacobian (one state or a batch);
- :mod:`~lhd_smpc.estimation.settings`: :class:`~lhd_smpc.estimation.settings.EkfSettings`;
- :mod:`~lhd_smpc.estimation.ekf`: the filter, :class:`~lhd_smpc.estimation.ekf.SlipEKF`, on
  filterpy's ``ExtendedKalmanFilter``;
- :mod:`~lhd_smpc.estimation.bank`: the bank of change hypotheses that catches slip steps (its
  storage, gate, batched update and mixture);
- :mod:`~lhd_smpc.estimation.trigger`: the lazy bank (``change_trigger``): a change detector on
  the innovations that starts the bank, and the buffer it is rebuilt from;
- :mod:`~lhd_smpc.estimation.estimate`: what the filter answers, and the filtered pose.
"""
