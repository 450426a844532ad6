"""
Tuning of the slip EKF (:class:`EkfSettings`): noises, the change-hypothesis bank, the gate.

Validated once, when the settings are made; the filter reads them without checking again.
"""

from dataclasses import dataclass, fields
import math

from lhd_smpc.estimation.process import MEASUREMENT_SIZE, SLIP
from lhd_smpc.validation import finite_number
import numpy as np
from scipy.stats import chi2

SLIP_MODELS = ('independent', 'tied')
INPUT_TIMINGS = ('interval_end', 'interval_start')


@dataclass(frozen=True)
class EkfSettings:
    """
    Tuning of :class:`SlipEKF`; every noise is a standard deviation.

    Process noises are spectral densities (standard deviation per square root of a second):
    over an interval ``dt`` a random walk of density ``q`` grows by a variance ``q**2 dt``.

    :param position_std: measurement noise of ``x_f`` and ``y_f`` [m]
    :param heading_std: measurement noise of ``theta_f`` [rad]
    :param articulation_std: measurement noise of ``gamma`` [rad]
    :param position_process_noise: unmodelled motion of the front axle [m/sqrt(s)]
    :param heading_process_noise: unmodelled yaw [rad/sqrt(s)]
    :param articulation_process_noise: articulation rate error [rad/sqrt(s)]
    :param slip_process_noise: random walk of each slip angle, its slow drift
        [rad/sqrt(s)]
    :param slip_jump_std: standard deviation of a slip step, added to each slip angle by a
        change hypothesis [rad]
    :param change_rate: prior rate of slip steps [1/s]; ``0`` switches step detection off
    :param change_interval: time between two change hypotheses (at most one per measurement)
        [s]
    :param change_window: age at which a new-change hypothesis is dropped; an alternative onset
        of a change taken over is kept twice as long [s]
    :param change_probability: posterior probability of a change at which the main filter
        takes it over [-]
    :param change_trigger: ``0`` runs the bank of change hypotheses at every step; above it,
        the bank runs only from when a CUSUM test on the main filter's normalised innovations
        exceeds this bound, rebuilt from the last ``change_window`` of measurements as if it had
        run all along, until no change is likely (:mod:`lhd_smpc.estimation.trigger`)
        [sqrt(s)]
    :param initial_alpha: rear slip at (re-)initialisation [rad]
    :param initial_beta: front slip at (re-)initialisation [rad]
    :param initial_slip_std: standard deviation of the initial slip [rad]
    :param min_speed: below this ``|v|`` the slip states are frozen [m/s]
    :param gate_probability: chi-square gate on the innovation (4 degrees of freedom): a
        measurement whose normalised innovation squared exceeds this quantile is rejected;
        ``1.0`` disables the gate [-]
    :param gate_timeout: after this long with every measurement gated out the filter
        re-initialises the pose from the measurement and widens the slip covariance to its
        initial value (a relocalisation jump the filter cannot follow); the track from before
        is predicted on for twice as long, and a measurement that fits it while the new one
        gates it out brings it back (the jump was a glitch that outlasted the timeout) [s]
    :param max_interval: a measurement more than this after the previous one re-initialises
        the pose the same way (the held inputs say nothing about a long gap) [s]
    :param max_substep: longest Runge-Kutta step of the prediction [s]
    :param slip_model: ``'independent'`` estimates ``alpha`` and ``beta`` apart (default);
        ``'tied'`` keeps ``alpha = beta`` as the paper assumes (the two states fully correlated)
    :param input_timing: ``'interval_end'``: the inputs given with a measurement were held over
        the interval that ends at it (what a simulator or a differentiated encoder reports);
        ``'interval_start'``: the inputs of the previous measurement were held until this one
    :raises ValueError: naming the field, for a non-finite or out-of-range value or an unknown
        choice
    """

    position_std: float = 0.02
    heading_std: float = 0.005
    articulation_std: float = 0.002
    position_process_noise: float = 0.002
    heading_process_noise: float = 0.0005
    articulation_process_noise: float = 0.002
    slip_process_noise: float = 0.002
    slip_jump_std: float = 0.05
    change_rate: float = 0.02
    change_interval: float = 0.04
    change_window: float = 2.0
    change_probability: float = 0.9
    change_trigger: float = 0.0
    initial_alpha: float = 0.0
    initial_beta: float = 0.0
    initial_slip_std: float = 0.05
    min_speed: float = 0.1
    gate_probability: float = 0.9999
    gate_timeout: float = 2.0
    max_interval: float = 1.0
    max_substep: float = 0.1
    slip_model: str = 'independent'
    input_timing: str = 'interval_end'

    def __post_init__(self):
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name in ('slip_model', 'input_timing'):
                continue
            finite_number(item.name, value)
        for name in ('position_std', 'heading_std', 'articulation_std', 'initial_slip_std',
                     'slip_jump_std', 'change_interval', 'change_window', 'gate_timeout',
                     'max_interval', 'max_substep'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'{name}: must be > 0, got {getattr(self, name)!r}')
        for name in ('position_process_noise', 'heading_process_noise',
                     'articulation_process_noise', 'slip_process_noise', 'change_rate',
                     'change_trigger', 'min_speed'):
            if getattr(self, name) < 0.0:
                raise ValueError(f'{name}: must be >= 0, got {getattr(self, name)!r}')
        for name in ('initial_alpha', 'initial_beta'):
            if abs(getattr(self, name)) >= 0.5 * math.pi:
                raise ValueError(f'{name}: must lie in (-pi/2, pi/2), got {getattr(self, name)!r}')
        for name in ('gate_probability', 'change_probability'):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f'{name}: must lie in (0, 1], got {getattr(self, name)!r}')
        if self.change_rate * self.change_interval >= 1.0:
            raise ValueError('change_rate: the prior probability of a change per '
                             f'change_interval must be < 1, got {self.change_rate!r} * '
                             f'{self.change_interval!r}')
        if self.slip_model not in SLIP_MODELS:
            raise ValueError(
                f'slip_model: expected one of {", ".join(SLIP_MODELS)}, got {self.slip_model!r}')
        if self.input_timing not in INPUT_TIMINGS:
            raise ValueError(f'input_timing: expected one of {", ".join(INPUT_TIMINGS)}, '
                             f'got {self.input_timing!r}')
        if self.slip_model == 'tied' and self.initial_alpha != self.initial_beta:
            raise ValueError('initial_alpha: must equal initial_beta when slip_model is tied, got '
                             f'{self.initial_alpha!r} and {self.initial_beta!r}')

    @property
    def gate_threshold(self):
        """Chi-square bound on the normalised innovation squared (``inf``: no gate)."""
        if self.gate_probability >= 1.0:
            return math.inf
        return float(chi2.ppf(self.gate_probability, MEASUREMENT_SIZE))

    @property
    def measurement_covariance(self):
        """``R = diag(position_std², position_std², heading_std², articulation_std²)``."""
        return np.diag(np.square([self.position_std, self.position_std, self.heading_std,
                                  self.articulation_std]))

    def process_density(self, frozen=False):
        """
        Continuous process noise ``Q_c`` (6 x 6) [unit²/s].

        Slip gets no noise when ``frozen``; in the tied model the two slip noises are one.
        """
        density = np.diag(np.square([
            self.position_process_noise, self.position_process_noise,
            self.heading_process_noise, self.articulation_process_noise, 0.0, 0.0]))
        if not frozen:
            density[SLIP, SLIP] = self._slip_block(self.slip_process_noise ** 2)
        return density

    def initial_slip_covariance(self):
        """Return the initial 2 x 2 covariance of ``[alpha, beta]``."""
        return self._slip_block(self.initial_slip_std ** 2)

    def jump_covariance(self):
        """Return the 2 x 2 covariance a change hypothesis adds to ``[alpha, beta]``."""
        return self._slip_block(self.slip_jump_std ** 2)

    def _slip_block(self, variance):
        if self.slip_model == 'tied':
            return np.full((2, 2), variance)
        return np.diag([variance, variance])
