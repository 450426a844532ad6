"""
Switching MPC: one MPC per slip set, the mode chosen by the estimated front slip (paper §III).

The slip sets partition ``|beta_hat|`` by their upper bounds ``b_1 < b_2 < ... < b_s``: set 1 is
``[0, b_1]``, set ``i`` is ``(b_{i-1}, b_i]`` (the paper's ``0 <= |beta_1| <= 0.02``,
``0.02 < |beta_2| <= 0.04``, ``0.04 < |beta_3| <= 0.09``). Mode ``i`` runs the MPC built on
the prediction model (the slip-aware one by default, or the paper's eqs. 20-21) linearised at
the set's nominal slip ``(alpha_i, beta_i)``.

Against chattering, a mode is left only when ``|beta_hat|`` passes the boundary of its set by
more than the hysteresis band, and not before the minimum dwell time in the mode has passed.
Transfer is bumpless: all modes share the last applied input (the ``du_0`` of eq. 22) and the
new mode is warm-started from the previous mode's plan. Slip beyond the last set selects the
last mode and raises ``beyond_last_set``. One set, or ``switching=False`` (mode 1 always), is the
non-switching controller.

The actuator (``actuator_time_constant``, ``actuator_delay`` of the MPC settings): the lag is a
state of every mode's model; before each solve the state is predicted from the measurement's
stamp to the instant the new command takes effect, through the commands already sent
(:class:`lhd_smpc.actuator.DelayCompensation`), and the curvature preview is moved along by
that time. The ideal actuator with a measurement of age 0 solves on the measured state itself.

The controller keeps its own commands and the measured articulation rate
(:meth:`~lhd_smpc.identification.IdentifiesActuator.observe_rate`) for the identification of
the actuator (:class:`lhd_smpc.identification.OnlineIdentification`, its ``identification``);
the fit runs every ``IDENTIFICATION_PERIOD`` in
:meth:`~lhd_smpc.identification.IdentifiesActuator.after_step`, which the loop calls once the
step's command is out, and with ``actuator_identification`` the identified lag and dead time are
used from the next step on (every mode rebuilt, warm-started from its plan, when they move by
more than ``RETUNE_SHARE`` or ``RETUNE_DELAY``); the first estimate acts at once, its fit made
in the step (:meth:`~lhd_smpc.identification.IdentifiesActuator.first_fit`).
"""

import bisect
from dataclasses import dataclass, field, replace
import math
import time
from typing import Optional, Tuple

from lhd_smpc import prediction, vehicle
from lhd_smpc.actuator import ActuatorParams, DelayCompensation
from lhd_smpc.identification import IdentifiesActuator, OnlineIdentification
from lhd_smpc.mpc import Mpc, MpcSettings, step_inputs
from lhd_smpc.validation import finite_number
import numpy as np


@dataclass(frozen=True)
class SwitchingSettings:
    """
    Slip sets, nominal slip per mode and the switching rule.

    :param slip_set_bounds: increasing upper bounds of ``|beta_hat|`` per set [rad]
    :param mode_alpha: nominal rear slip of each mode [rad]
    :param mode_beta: nominal front slip of each mode [rad]
    :param hysteresis: band beyond a set's boundary before its mode is left [rad]
    :param dwell_time: minimum time in a mode before the next switch [s]
    :param switching: ``False``: always mode 1 (the non-switching controller)
    :raises ValueError: naming the field
    """

    slip_set_bounds: Tuple[float, ...] = (0.02, 0.04, 0.09)
    mode_alpha: Tuple[float, ...] = (0.01, 0.03, 0.065)
    mode_beta: Tuple[float, ...] = (0.01, 0.03, 0.065)
    hysteresis: float = 0.005
    dwell_time: float = 1.0
    switching: bool = True

    def __post_init__(self):
        for name in ('slip_set_bounds', 'mode_alpha', 'mode_beta'):
            values = tuple(getattr(self, name))
            for index, value in enumerate(values):
                finite_number(f'{name}[{index}]', value)
            object.__setattr__(self, name, tuple(float(v) for v in values))
        bounds = self.slip_set_bounds
        if not bounds:
            raise ValueError('slip_set_bounds: at least one set is needed')
        if bounds[0] <= 0.0:
            raise ValueError(f'slip_set_bounds: must be > 0, got {bounds[0]!r}')
        if any(b <= a for a, b in zip(bounds, bounds[1:])):
            raise ValueError(f'slip_set_bounds: must be strictly increasing, got {list(bounds)}')
        for name in ('mode_alpha', 'mode_beta'):
            if len(getattr(self, name)) != len(bounds):
                raise ValueError(f'{name}: expected one value per set ({len(bounds)}), got '
                                 f'{len(getattr(self, name))}')
        for name in ('hysteresis', 'dwell_time'):
            finite_number(name, getattr(self, name), 0.0)
        gaps = np.diff((0.0,) + bounds)
        if 2.0 * self.hysteresis >= gaps.min():
            raise ValueError(f'hysteresis: must be below half the narrowest set '
                             f'({gaps.min() / 2.0:g}), got {self.hysteresis!r}')
        if not isinstance(self.switching, bool):
            raise ValueError(f'switching: expected a bool, got {self.switching!r}')

    @property
    def modes(self):
        """Return the number of modes that are built: the sets, or 1 when disabled."""
        return len(self.slip_set_bounds) if self.switching else 1


def slip_set(beta_abs, bounds):
    """
    Return ``(index, beyond)``: the 0-based set holding ``|beta|`` and whether it is past all.

    Set ``i`` is ``(b_{i-1}, b_i]``; past the last bound (or NaN) the last set is returned.
    """
    if not beta_abs <= bounds[-1]:
        return len(bounds) - 1, True
    # The first bound >= |beta| (bounds strictly increasing).
    return bisect.bisect_left(bounds, beta_abs), False


class ModeSelector:
    """
    Choose the mode from ``|beta_hat|`` with a hysteresis band and a minimum dwell time.

    :param settings: :class:`SwitchingSettings`
    """

    def __init__(self, settings):
        self.settings = settings
        self.mode = None             # 0-based
        self.entered = -math.inf

    def select(self, beta_hat, now):
        """
        Return ``(mode 0-based, switched, beyond_last_set)`` for the slip ``beta_hat`` at ``now``.

        :param now: time [s] (any monotonic clock)
        """
        s = self.settings
        beta_abs = abs(beta_hat)
        candidate, beyond = slip_set(beta_abs, s.slip_set_bounds)
        if not s.switching:
            self.mode = 0
            return 0, False, beta_abs > s.slip_set_bounds[-1]
        if self.mode is None:
            self.mode, self.entered = candidate, now
            return candidate, False, beyond
        current = self.mode
        if candidate == current or now - self.entered < s.dwell_time - 1e-9:
            return current, False, beyond
        if candidate > current:
            leave = beta_abs > s.slip_set_bounds[current] + s.hysteresis
        else:
            leave = beta_abs < s.slip_set_bounds[current - 1] - s.hysteresis
        if not leave:
            return current, False, beyond
        self.mode, self.entered = candidate, now
        return candidate, True, beyond

    def reset(self):
        """Forget the mode (the next call picks the set holding the slip directly)."""
        self.mode = None
        self.entered = -math.inf


@dataclass
class ControlResult:
    """
    One step of the switching controller.

    :param u: articulation rate to apply [rad/s], always finite
    :param mode: active mode, 1-based
    :param switched: the mode changed at this step
    :param plan: the active mode's ``u_0..u_{Nc-1}`` [rad/s]
    :param predicted: predicted ``[e_d, e_h, e_c]`` at ``k = 0..N_p`` (N_p + 1, 3)
    :param predicted_gamma: predicted ``gamma`` at ``k = 0..N_p`` [rad]
    :param status: solver status text
    :param iterations: solver iterations
    :param solve_time: time of update, solve and extraction [s]
    :param slack: slack used per error bound
    :param saturated: the input is limited by the rate or articulation bound
    :param beyond_last_set: ``|beta_hat|`` lies past the last slip set
    :param fallback: ``''``, ``'shifted_plan'`` or ``'zero'``
    """

    u: float
    mode: int
    switched: bool
    plan: np.ndarray
    predicted: np.ndarray
    predicted_gamma: np.ndarray
    status: str
    iterations: int
    solve_time: float
    slack: np.ndarray = field(default_factory=lambda: np.zeros(3))
    saturated: bool = False
    beyond_last_set: bool = False
    fallback: str = ''


class SwitchingController(IdentifiesActuator):
    """
    The switching MPC: a bank of :class:`lhd_smpc.mpc.Mpc`, one per slip set.

    :param mpc_settings: :class:`lhd_smpc.mpc.MpcSettings` shared by all modes
    :param switching: :class:`SwitchingSettings`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams`
    :param fast: :class:`lhd_smpc.mpc.Mpc`'s, for every mode
    :param unconstrained_first: :class:`lhd_smpc.mpc.Mpc`'s, for every mode
    """

    def __init__(self, mpc_settings=None, switching=None, params=None, fast=True,
                 unconstrained_first=True):
        self.mpc_settings = mpc_settings if mpc_settings is not None else MpcSettings()
        self.switching = switching if switching is not None else SwitchingSettings()
        self.params = params if params is not None else vehicle.VehicleParams()
        self.controllers = [
            Mpc(self.mpc_settings, self.params, alpha, beta, fast, unconstrained_first)
            for alpha, beta in list(zip(self.switching.mode_alpha,
                                        self.switching.mode_beta))[:self.switching.modes]]
        self.selector = ModeSelector(self.switching)
        self.u_prev = 0.0
        self.steps = 0
        self.compensation = DelayCompensation(ActuatorParams(
            self.mpc_settings.actuator_time_constant, self.mpc_settings.actuator_delay))
        #: The time [s] the last solve predicted over: the measurement's age plus the delay.
        self.compensated = 0.0
        self.identification = OnlineIdentification(self.params)

    @property
    def identifying(self):
        """Return whether the identified actuator is used (``actuator_identification``)."""
        return self.mpc_settings.actuator_identification

    @property
    def mode(self):
        """Return the active mode, 1-based (1 before the first step)."""
        return 1 if self.selector.mode is None else self.selector.mode + 1

    def step(self, errors, gamma, speed, curvature_preview, alpha_hat, beta_hat,
             now: Optional[float] = None, measured_at: Optional[float] = None):
        """
        Select the mode and solve its MPC.

        :param errors: ``[e_d, e_h, e_c]`` [m, rad, 1/m] from the tracking_error node
        :param gamma: measured articulation [rad]
        :param speed: front speed [m/s]
        :param curvature_preview: curvature of the ``N_p`` prediction intervals [1/m]
        :param alpha_hat: estimated rear slip [rad]
        :param beta_hat: estimated front slip [rad]
        :param now: time [s] for the dwell time and the command's stamp; default: steps times
            ``T_s``
        :param measured_at: stamp [s] of the measurement the inputs come from (default
            ``now``): with a later ``now`` or a non-ideal actuator, the state is predicted to
            ``now + actuator_delay`` through the commands sent
        :return: :class:`ControlResult`
        :raises ValueError: naming a non-finite, implausible or wrongly shaped argument
        """
        errors, gamma, speed, preview, alpha_hat, beta_hat, u_prev = step_inputs(
            errors, gamma, speed, curvature_preview, alpha_hat, beta_hat, self.u_prev,
            self.mpc_settings.prediction_horizon)
        if now is None:
            now = self.steps * self.mpc_settings.control_period
        previous = self.selector.mode
        index, switched, beyond = self.selector.select(beta_hat, now)
        controller = self.controllers[index]
        if switched and previous is not None:
            controller.warm_start_from(self.controllers[previous].plan)
        if self.first_fit(now):
            controller = self.controllers[index]  # every mode rebuilt for the actuator
        x0 = None
        stamp = now if measured_at is None else measured_at
        if self.compensation.needed or stamp < now:
            controller._maybe_rebuild(speed)
            x0, preview = self._predict(controller.model, errors, gamma, speed, preview,
                                        beta_hat, stamp, now)
        # Checked above: the mode's MPC skips step_inputs (Mpc._step).
        start = time.perf_counter()
        u, plan, predicted, predicted_gamma, status, _, iterations, slack, saturated, \
            fallback = controller._step(errors, gamma, speed, preview, alpha_hat, beta_hat,
                                        u_prev, x0)
        solve_time = time.perf_counter() - start
        self.compensation.record(now, u)
        self.identification.command(now, u)
        self.u_prev = u
        self.steps += 1
        # The fields in their order: a call by position takes half the time of one by name.
        return ControlResult(u, index + 1, switched, plan, predicted, predicted_gamma, status,
                             iterations, solve_time, slack, saturated, beyond, fallback)

    def prepare(self):
        """Set up every mode's QPs within ``speed_range`` (:meth:`lhd_smpc.mpc.Mpc.prepare`)."""
        return sum(controller.prepare() for controller in self.controllers)

    def use_actuator(self, actuator):
        """
        Use the identified ``actuator`` (:class:`~lhd_smpc.actuator.ActuatorParams`).

        Every mode is rebuilt with its own ``fast`` and ``unconstrained_first`` and
        warm-started from its plan; the settings change only once all modes are built.
        """
        settings = replace(self.mpc_settings, actuator_time_constant=actuator.time_constant,
                           actuator_delay=actuator.delay)
        old = self.controllers
        controllers = [Mpc(settings, self.params, mpc.alpha, mpc.beta, mpc.fast,
                           mpc.unconstrained_first) for mpc in old]
        self.mpc_settings = settings
        self.controllers = controllers
        for new, previous in zip(controllers, old):
            new.warm_start_from(previous.plan)
        self.compensation.set_params(actuator)

    def _predict(self, model, errors, gamma, speed, preview, beta_hat, stamp, now):
        """
        Return ``(x0, preview)`` at the instant the new command takes effect.

        The state at ``stamp`` (with the lag's rate then) goes through the commands acting up
        to ``now + d`` (:meth:`lhd_smpc.prediction.ErrorModel.propagate`); the preview,
        sampled every ``T_s`` from ``stamp``, is interpolated that much further along (its
        last value held).
        """
        compensation = self.compensation
        start, end = compensation.interval(stamp, now)
        x0 = model.initial_state(errors, gamma, compensation.rate_at(start))
        x0 = model.propagate(x0, compensation.segments(start, now), speed, beta_hat, preview)
        self.compensated = end - start
        shift = self.compensated / self.mpc_settings.control_period
        if shift > 0.0 and len(preview) > 1:
            index = np.arange(len(preview), dtype=float)
            shifted = np.interp(index + shift, index, preview)
            if model.model == 'slip_aware':
                # e_c relative to the shifted preview's first curvature, not to the one of the
                # interval it ends in (propagate applied the jumps up to there).
                reached = min(int(math.floor(shift + 1e-9)), len(preview) - 1)
                x0[prediction.E_C] -= shifted[0] - preview[reached]
            preview = shifted
        # The hinge stops at its bounds, which the linear model does not know.
        x0[prediction.GAMMA] = min(max(x0[prediction.GAMMA], self.params.gamma_min),
                                   self.params.gamma_max)
        return x0, preview

    def carry_over(self, other):
        """Take the last input, mode and plan of another controller (after a rebuild)."""
        self.u_prev = other.u_prev
        self.steps = other.steps
        self.compensation.buffer = other.compensation.buffer
        self.compensation.set_params(self.compensation.params)
        self.compensation.lag.rate = other.compensation.lag.rate
        self.compensation.lag.time = other.compensation.lag.time
        self.identification = other.identification
        if other.selector.mode is not None:
            mode = min(other.selector.mode, len(self.controllers) - 1)
            self.selector.mode = mode
            self.selector.entered = other.selector.entered
            self.controllers[mode].warm_start_from(other.controllers[other.selector.mode].plan)

    def reset(self):
        """Forget the mode, the last input and every plan."""
        self.selector.reset()
        self.u_prev = 0.0
        self.steps = 0
        self.compensation.reset()
        self.identification.reset()
        for controller in self.controllers:
            controller.reset()
