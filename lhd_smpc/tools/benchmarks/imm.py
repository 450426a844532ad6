"""
filterpy's ``IMMEstimator`` with a steady and a jump slip model: the reference for the bank.

The alternative to :class:`~lhd_smpc.estimation.ekf.SlipEKF`'s bank of change hypotheses
(:mod:`lhd_smpc.estimation.bank`) that filterpy offers: an interacting multiple model estimator
(Bar-Shalom, Li, Kirubarajan 2001, §11.6) over two filterpy ``ExtendedKalmanFilter``, each with
the EKF's process model (:mod:`lhd_smpc.estimation.process`) and measurement. The steady model
is the SlipEKF's main filter (slip random walk of ``slip_process_noise``); the jump model lets
the slip step, its slip density adding ``slip_jump_std²`` per second of the measurement
interval. The Markov chain enters the jump model at the prior rate of a step
(``change_rate``) and leaves it within about ``JUMP_DWELL`` seconds. filterpy's own predict and
update run; only the nonlinear prediction is supplied. The ``ekf`` benchmark runs it on the
same data as the SlipEKF (``circle_run(estimator=ImmSlipEstimator)``).
"""

import math

from filterpy.kalman import ExtendedKalmanFilter, IMMEstimator
from lhd_smpc.estimation.estimate import SlipEstimate
from lhd_smpc.estimation.process import (ALPHA, BETA, discrete_process_noise, H,
                                         MEASUREMENT_SIZE, POSE, residual, SLIP, STATE_SIZE,
                                         THETA, transition)
from lhd_smpc.estimation.settings import EkfSettings
from lhd_smpc.vehicle import VehicleParams
import numpy as np

JUMP_DWELL = 0.4  # mean time in the jump model [s]


class _Model(ExtendedKalmanFilter):
    """A filterpy EKF with the slip EKF's process model; ``update(z)`` as the IMM calls it."""

    def __init__(self, params, settings, slip_density):
        super().__init__(dim_x=STATE_SIZE, dim_z=MEASUREMENT_SIZE)
        self.params, self.max_substep = params, settings.max_substep
        self.density = settings.process_density()
        self.density[SLIP, SLIP] = np.diag((slip_density, slip_density))
        self.R = settings.measurement_covariance

    def predict_x(self, u=0):
        """Propagate ``x`` over ``u = (duration, speed, gamma_rate)``; set ``F`` and ``Q``."""
        duration, speed, gamma_rate = u
        state, self.F = transition(self.x[:, 0], duration, speed, gamma_rate, self.params,
                                   self.max_substep)
        self.Q = discrete_process_noise(self.density, self.F, duration)
        self.x = state.reshape(STATE_SIZE, 1)

    def update(self, z):
        """Update as filterpy does, with ``H`` and the heading innovation wrapped."""
        super().update(z, lambda _: H, lambda x: H @ x,
                       residual=lambda a, b: residual(a[:, 0], b[:, 0]).reshape(-1, 1))


class ImmSlipEstimator:
    """
    The slip EKF's interface (``step``, ``x``, ``P``) over filterpy's ``IMMEstimator``.

    :param params: vehicle geometry
    :param settings: the SlipEKF's tuning (noises, ``slip_jump_std``, ``change_rate``)
    :param period: the mean measurement interval, which the Markov chain is set up for [s]
    """

    def __init__(self, params=VehicleParams(), settings=EkfSettings(), period=0.2):
        self.params, self.settings, self.period = params, settings, period
        self.imm = None
        self.stamp = None

    def _start(self, z):
        settings, period = self.settings, self.period
        models = [_Model(self.params, settings, settings.slip_process_noise ** 2),
                  _Model(self.params, settings, settings.slip_jump_std ** 2 / period)]
        state = np.zeros(STATE_SIZE)
        state[POSE] = z
        state[ALPHA], state[BETA] = settings.initial_alpha, settings.initial_beta
        covariance = np.zeros((STATE_SIZE, STATE_SIZE))
        covariance[POSE, POSE] = settings.measurement_covariance
        covariance[SLIP, SLIP] = settings.initial_slip_covariance()
        for model in models:
            model.x, model.P = state.reshape(-1, 1).copy(), covariance.copy()
        enter = -math.expm1(-settings.change_rate * period)
        leave = -math.expm1(-period / JUMP_DWELL)
        matrix = np.array(((1.0 - enter, enter), (leave, 1.0 - leave)))
        self.imm = IMMEstimator(models, np.array((1.0 - enter, enter)), matrix)

    def step(self, stamp, z, speed, gamma_rate):
        """Predict to ``stamp`` with the inputs held and fuse ``z``; return the estimate."""
        z = np.asarray(z, dtype=float)
        if self.imm is None:
            self._start(z)
        else:
            self.imm.predict((stamp - self.stamp, float(speed), float(gamma_rate)))
            self.imm.update(z.reshape(-1, 1))
        self.stamp = stamp
        state, covariance = self.x, self.P
        return SlipEstimate(stamp=stamp, alpha=float(state[ALPHA]), beta=float(state[BETA]),
                            covariance=covariance[SLIP, SLIP].copy(), state=state,
                            state_covariance=covariance, accepted=True, frozen=False)

    def notify_change(self):
        """Not supported: the IMM has no onset to be told."""

    @property
    def x(self):
        """Return the IMM's combined state (a copy), heading wrapped."""
        state = self.imm.x[:, 0].copy()
        state[THETA] = math.remainder(state[THETA], 2.0 * math.pi)
        return state

    @property
    def P(self):  # noqa: N802 - the customary name of the covariance
        """Return the IMM's combined covariance (a copy)."""
        return self.imm.P.copy()


class PlainEkf:
    """
    One filterpy ``ExtendedKalmanFilter`` with the steady model: filterpy's predict and update.

    The timing reference of the ``ekf`` benchmark: what one step of filterpy's EKF costs with
    this process model, no gate and no bank.
    """

    def __init__(self, params=VehicleParams(), settings=EkfSettings(), period=0.2):
        self.model = _Model(params, settings, settings.slip_process_noise ** 2)
        self.stamp = None

    def step(self, stamp, z, speed, gamma_rate):
        """Predict to ``stamp`` with the inputs held and fuse ``z``."""
        z = np.asarray(z, dtype=float)
        if self.stamp is None:
            self.model.x = np.zeros((STATE_SIZE, 1))
            self.model.x[POSE, 0] = z
            self.model.P = np.eye(STATE_SIZE) * 1e-4
        else:
            self.model.predict((stamp - self.stamp, float(speed), float(gamma_rate)))
            self.model.update(z.reshape(-1, 1))
        self.stamp = stamp
