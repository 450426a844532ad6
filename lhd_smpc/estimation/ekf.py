"""
The slip EKF (Nayl et al., MED 2012, §II.B, §III): :class:`SlipEKF`.

The paper switches its controllers on the estimated slip and names the extended Kalman filter
as the estimator. The main filter is filterpy's ``ExtendedKalmanFilter`` with the nonlinear
prediction of :mod:`lhd_smpc.estimation.process` supplied (filterpy's own predict is linear):
filterpy's predict ``P = F P F' + Q`` and Joseph-form update, without its copies of prior,
posterior and measurement, which nothing here reads (``_Filter.propagate``, ``_Filter.fuse``).
While change hypotheses run, the main filter's prediction and update are the same formulas
evaluated in one batch with theirs (:meth:`~lhd_smpc.estimation.bank.HypothesisBank.fuse`):
one pass of numpy calls for all, instead of a pass of its own.

Observability: the course ``theta_f + beta`` that the position track shows, against the measured
heading, gives ``beta`` (eqs. 9, 10); the yaw rate against the measured articulation gives
``beta - alpha`` (eq. 14). Both are observable whenever ``v != 0``, on a straight line as on a
curve, as long as the heading is measured. At ``v = 0`` neither is: below ``min_speed`` the
slip states are frozen (their gain is zero: a Schmidt update; no process noise), so they neither
drift nor lose covariance.

Slip steps are caught by the bank of change hypotheses (:mod:`lhd_smpc.estimation.bank`). When
a new change is more probable than ``change_probability`` the most probable hypothesis becomes
the main filter and the other hypotheses stay as alternative onsets of that change, scored
against it (the onset is often uncertain by a tenth of a second for a while, and a filter
started at the wrong one is biased); an alternative that becomes more probable than the main
filter takes its place. New changes are dropped at the age ``change_window``, alternative
onsets at twice that. Collapsing the bank into one Gaussian instead would throw away what the
data say about the onset and settle about twice as slowly (``python -m lhd_smpc.tools.benchmarks
ekf``). With ``change_trigger > 0`` the bank runs only while a change detector on the main
filter's innovations says the slip may have changed, rebuilt then from the last ``change_window``
of measurements as it would have run (:mod:`~lhd_smpc.estimation.trigger`).

The estimate decides whether a new change happened: while a new change is less probable than
not, its mean is the mixture of the main filter and its alternatives, otherwise that of the new
changes. A barely supported new change thus does not pull the estimate (a hypothesis a few
measurements old has a wild slip mean), and its covariance is the mean square error of that mean
under the whole mixture, so the 3 sigma bound still covers every hypothesis.

A fix the gate rejects moves neither the state nor the pose (:mod:`lhd_smpc.estimation.
estimate`): through a localisation glitch both follow the model's prediction. A glitch's fixes
share one jump, which the first of them measures against the prediction, so the estimate names
it (``SlipEstimate.jump``) and ``odometry/gated`` carries the fix less it, which still moves as
the vehicle does (a slip step under the glitch shows there, not in the prediction). Only when every
fix has been gated out for ``gate_timeout`` is the pose re-initialised from the fixes (a
relocalisation); the track from before is then predicted on for a while, and the first fix
that fits it again, while the new track rejects it, brings it back, so a glitch that outlasts
the timeout does not lock the true pose out afterwards.
"""

from collections import Counter
import math
from typing import Optional

from filterpy.kalman import ExtendedKalmanFilter
from lhd_smpc.estimation.bank import ALTERNATIVE_LIFETIME, gate_terms, HypothesisBank
from lhd_smpc.estimation.estimate import SlipEstimate
from lhd_smpc.estimation.process import (ALPHA, BETA, discrete_process_noise, H, IDENTITY,
                                         MEASUREMENT_SIZE, POSE, SLIP, STATE_SIZE, THETA,
                                         tie_rows, transition, transition_batch, wrap)
from lhd_smpc.estimation.settings import EkfSettings
from lhd_smpc.estimation.trigger import TriggeredBank
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.vehicle import VehicleParams
import numpy as np

REJECTION_KINDS = ('non_finite', 'out_of_order', 'gate')
BANKS = ('vectorised', 'filters')
# The track from before a gate-timeout re-initialisation is kept this many gate_timeout.
HELD_LIFETIME = 2.0
POSITION = slice(0, 2)


class _Filter(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear prediction of :func:`transition`."""

    def __init__(self, params):
        super().__init__(dim_x=STATE_SIZE, dim_z=MEASUREMENT_SIZE)
        self.params = params

    def predict_x(self, u=0):
        """
        Propagate ``x`` over ``u = (duration, speed, gamma_rate, max_substep, density)``.

        Sets ``F`` and the discrete ``Q`` (which depends on ``F``), both of which filterpy's
        ``predict`` then uses for ``P = F P F' + Q``.
        """
        duration, speed, gamma_rate, max_substep, density = u
        state, self.F = transition(self.x[:, 0], duration, speed, gamma_rate, self.params,
                                   max_substep)
        self.Q = discrete_process_noise(density, self.F, duration)
        state[THETA] = wrap(float(state[THETA]))
        self.x = state.reshape(STATE_SIZE, 1)

    def propagate(self, u):
        """Predict as filterpy's ``predict`` (``predict_x``, ``P = F P F' + Q``), no copies."""
        self.predict_x(u)
        self.P = np.dot(self.F, self.P).dot(self.F.T) + self.Q

    def fuse(self, innovation):
        """
        Update as filterpy's ``update`` does, with ``H``, ``h(s) = H s``.

        The same arithmetic (Joseph form ``P = (I - K H) P (I - K H)' + K R K'``), without
        filterpy's argument handling and copies of the measurement and posterior, which
        nothing here reads, and with the products by ``H = [I 0]`` taken as what they are
        exactly: ``P H'`` the first four columns of ``P``, ``K H`` the gain in the first four
        columns.

        :param innovation: ``z - H x`` with the heading wrapped (:func:`residual`), (4,)
        """
        pht = self.P[:, :MEASUREMENT_SIZE]
        self.S = pht[:MEASUREMENT_SIZE] + self.R
        self.SI = np.linalg.inv(self.S)
        self.K = pht.dot(self.SI)
        self.y = innovation.reshape(MEASUREMENT_SIZE, 1)
        self.x = self.x + np.dot(self.K, self.y)
        factor = IDENTITY.copy()
        factor[:, :MEASUREMENT_SIZE] -= self.K
        self.P = np.dot(factor, self.P).dot(factor.T) + np.dot(self.K, self.R).dot(self.K.T)


class SlipEKF(TriggeredBank):
    """
    Extended Kalman filter for the slip angles of an articulated vehicle.

    Feed it every measurement with :meth:`step`; it predicts to the measurement's stamp with
    the inputs held (see ``EkfSettings.input_timing``), gates and fuses the measurement, and
    returns a :class:`SlipEstimate`. The first valid measurement initialises the pose (slip from
    the settings). Rejected, never fused: non-finite stamps, measurements or inputs
    (``non_finite``; time does not advance), stamps not after the last one (``out_of_order``),
    and innovations beyond the chi-square gate (``gate``; the state is still predicted). Slip
    steps are caught by the bank of change hypotheses described in the module docstring.

    The main filter is a filterpy ``ExtendedKalmanFilter``. The change hypotheses are the same
    filter on other states: ``bank='vectorised'`` (default) predicts and updates the main filter
    and all of them in one pass of numpy array operations (:func:`transition_batch`, batched
    gate and Joseph-form Kalman update: :meth:`HypothesisBank.fuse`; the main filter alone, as
    filterpy's filter, while no hypothesis runs; with ``change_trigger``, only while a change is
    suspected: :mod:`~lhd_smpc.estimation.trigger`); ``bank='filters'`` runs each through a
    filterpy filter in turn, the reference the vectorised bank is tested against (the same
    results to rounding, several times slower per step).

    :param params: vehicle geometry (``l_f``, ``l_r`` are used)
    :param settings: tuning
    :param bank: ``'vectorised'`` or ``'filters'``
    :raises ValueError: naming the argument of a wrong type or an unknown ``bank``
    """

    def __init__(self, params: VehicleParams = VehicleParams(),
                 settings: EkfSettings = EkfSettings(), bank: str = 'vectorised'):
        if not isinstance(params, VehicleParams):
            raise ValueError(f'params: expected VehicleParams, got {type(params).__name__}')
        if bank not in BANKS:
            raise ValueError(f'bank: expected one of {", ".join(BANKS)}, got {bank!r}')
        self.params = params
        self.bank = bank
        self._filter = _Filter(params)
        self._engine = _Filter(params)
        self._bank = HypothesisBank()
        self._trigger = None
        self.update_settings(settings)
        self.reset()

    def update_settings(self, settings: EkfSettings):
        """
        Change the tuning; the state, covariance and counts are kept.

        The running new-change hypotheses get the prior of the new ``change_rate`` over the
        time each covers (a new ``change_interval`` applies to the hypotheses started from now
        on); with ``change_rate`` 0 they are dropped, and a switch to the tied slip model ties
        the main filter and restarts the bank.
        """
        if not isinstance(settings, EkfSettings):
            raise ValueError(f'settings: expected EkfSettings, got {type(settings).__name__}')
        previous = getattr(self, 'settings', None)
        self.settings = settings
        self._gate = settings.gate_threshold
        self._density = {frozen: settings.process_density(frozen) for frozen in (False, True)}
        self._filter.R = self._engine.R = settings.measurement_covariance
        self._noise = np.diag(settings.measurement_covariance).copy()
        self._jump = settings.jump_covariance()
        self._configure_trigger(settings)
        bank = getattr(self, '_bank', None)
        if bank is not None and len(bank):
            if settings.change_rate > 0.0:
                # A bank runs only while change_rate > 0: the previous rate was > 0 too.
                bank.reprice(previous.change_rate, settings.change_rate)
                self._change_probability = bank.new_change(bank.weights())
            else:
                self._clear_bank()
                self._change_probability = 0.0
        if settings.slip_model == 'tied' and getattr(self, 'stamp', None) is not None:
            # Switched to the tied model while running: tie the main filter, restart the bank.
            self._tie(self._filter)
            self._clear_bank()

    def reset(self, z=None, stamp=None, alpha=None, beta=None):
        """
        Re-initialise the filter and zero its counts.

        Without ``z`` the next valid measurement initialises the pose. With ``z`` (and
        ``stamp``) the pose is set now. ``alpha``/``beta`` override the initial slip.

        :raises ValueError: ``z`` given without a finite ``stamp``, or not 4 finite values;
            ``alpha`` or ``beta`` not finite or outside (-pi/2, pi/2) (as ``initial_alpha``
            and ``initial_beta``); ``alpha`` and ``beta`` apart in the tied slip model. The
            filter is left as it was.
        """
        initial = (self.settings.initial_alpha if alpha is None else float(alpha),
                   self.settings.initial_beta if beta is None else float(beta))
        for name, value in zip(('alpha', 'beta'), initial):
            if not abs(value) < 0.5 * math.pi:
                raise ValueError(f'{name}: must be finite and lie in (-pi/2, pi/2), got '
                                 f'{value!r}')
        if self.settings.slip_model == 'tied' and initial[0] != initial[1]:
            raise ValueError(f'alpha: must equal beta in the tied slip model, got {initial[0]!r} '
                             f'and {initial[1]!r}')
        if z is not None:
            z = np.asarray(z, dtype=float)
            if z.shape != (MEASUREMENT_SIZE,) or not np.all(np.isfinite(z)):
                raise ValueError(f'z: expected 4 finite values [x, y, theta, gamma], got {z!r}')
            if stamp is None or not math.isfinite(stamp):
                raise ValueError(f'stamp: expected a finite time with z, got {stamp!r}')
        self.rejected = Counter(dict.fromkeys(REJECTION_KINDS, 0))
        self.reinitialised = 0
        self.reacquired = 0
        self.changes = 0
        self.stamp = None
        self._last_accepted = None
        # (re-initialisation stamp, x, P) of the track before a gate-timeout re-initialisation.
        self._held = None
        self._held_nis = math.nan
        # Position offset [m] of the fixes since the first one gated out, or None; the
        # position of the last fix taken and of the estimate there.
        self._jump_offset = None
        self._last_taken = None
        self._previous_inputs = None
        self._clear_bank()
        self._change_probability = 0.0
        # Start of the main filter's slip step; read when the main filter becomes an
        # alternative onset, which needs a take-over first (that sets it).
        self._onset = None
        self._initial_slip = initial
        if z is not None:
            self._initialise(float(stamp), z)

    @property
    def initialised(self):
        """Whether a measurement has set the pose since the last reset."""
        return self.stamp is not None

    @property
    def x(self):
        """State ``[x_f, y_f, theta_f, gamma, alpha, beta]`` of the main filter (a copy)."""
        return self._filter.x[:, 0].copy()

    @property
    def P(self):  # noqa: N802 - the customary name of the covariance
        """State covariance of the main filter (a copy)."""
        return self._filter.P.copy()

    @property
    def hypotheses(self):
        """Return the number of change hypotheses running."""
        return len(self._bank)

    def notify_change(self):
        """
        Tell the filter the slip has just changed (e.g. the vehicle entered a mapped wet patch).

        Widens the slip covariance by ``slip_jump_std`` now, as a change hypothesis would, and
        drops the running hypotheses. Nothing happens before the first measurement.
        """
        if not self.initialised:
            return
        self._filter.P[SLIP, SLIP] += self._jump
        self._clear_bank()
        self._change_probability = 0.0

    def estimate(self):
        """Return the current estimate without a measurement (``None`` before the first)."""
        if not self.initialised:
            return None
        return self._estimate(False, False, 'no measurement')

    def step(self, stamp, z, speed, gamma_rate) -> Optional[SlipEstimate]:
        """
        Predict to ``stamp`` and fuse the measurement ``z``.

        :param stamp: measurement time [s]; must be after the previous one
        :param z: ``[x_f, y_f, theta_f, gamma]`` [m, m, rad, rad]
        :param speed: front wheel speed ``v`` [m/s] (as wheel odometry reports it: no slip)
        :param gamma_rate: articulation rate ``u`` [rad/s]
        :return: the estimate at ``stamp`` (at the last valid stamp for a rejected
            non-finite or out-of-order measurement); ``None`` while no valid measurement has
            initialised the filter
        """
        z = np.asarray(z, dtype=float).reshape(-1)
        try:
            values = (float(stamp), float(speed), float(gamma_rate))
        except (TypeError, ValueError):
            return self._reject('non_finite', 'stamp, speed and gamma_rate must be numbers')
        if z.shape != (MEASUREMENT_SIZE,):
            return self._reject(
                'non_finite', f'z: expected 4 values [x, y, theta, gamma], got shape {z.shape}')
        stamp, speed, gamma_rate = values
        if not (math.isfinite(stamp) and math.isfinite(speed) and math.isfinite(gamma_rate)
                and all(map(math.isfinite, z.tolist()))):
            names = [name for name, value in zip(('x', 'y', 'theta', 'gamma'), z)
                     if not math.isfinite(value)]
            names += [name for name, value in zip(('stamp', 'speed', 'gamma_rate'), values)
                      if not math.isfinite(value)]
            return self._reject('non_finite', 'non-finite ' + ', '.join(names))
        minimum = self.settings.min_speed
        if not self.initialised:
            self._initialise(stamp, z)
            self._previous_inputs = (speed, gamma_rate)
            return self._estimate(True, abs(speed) < minimum)
        if stamp <= self.stamp:
            return self._reject('out_of_order',
                                f'stamp {stamp:.9f} s is not after {self.stamp:.9f} s')
        held = (speed, gamma_rate)
        if self.settings.input_timing == 'interval_start':
            held = self._previous_inputs
        self._previous_inputs = (speed, gamma_rate)
        frozen = abs(held[0]) < minimum or abs(speed) < minimum
        duration = stamp - self.stamp
        if duration > self.settings.max_interval:
            self._reinitialise_pose(stamp, z)
            return self._estimate(True, frozen)
        after_accepted = self._last_accepted == self.stamp
        self.stamp = stamp
        propagated = self._propagate_bank(duration, held, frozen)
        if propagated is not None:
            accepted, nis, evidence = self._fuse_bank(duration, z, propagated)
        else:
            accepted, nis, log_likelihood = self._advance(self._filter, duration, z, held,
                                                          frozen)
            evidence = None
            if len(self._bank):
                evidence = self._advance_filters(duration, z, held) - log_likelihood
        jump = self._glitch_jump(z, accepted, after_accepted)
        if self._trigger is None or self.settings.change_rate <= 0.0:
            weights = self._update_hypotheses(duration, frozen, evidence)
        else:
            accepted, nis, weights = self._triggered_hypotheses(duration, z, held, frozen,
                                                                accepted, nis, evidence)
        if self._held is not None and self._advance_held(duration, z, held, frozen, accepted):
            return self._estimate(True, frozen, nis=self._held_nis)
        if accepted:
            self._last_accepted = stamp
            return self._estimate(True, frozen, nis=nis, weights=weights)
        if stamp - self._last_accepted > self.settings.gate_timeout:
            before = (stamp, self._filter.x.copy(), self._filter.P.copy())
            self._reinitialise_pose(stamp, z)
            self._held = before
            return self._reject('gate', f'innovation {nis:.3g} > {self._gate:.3g} for longer '
                                'than gate_timeout: pose re-initialised', frozen, nis)
        if jump is not None:
            dx, dy = jump.tolist()
            return self._reject('gate', f'normalised innovation squared {nis:.3g} exceeds '
                                f'{self._gate:.3g}: a glitch, the fix fits less a jump of '
                                f'{math.hypot(dx, dy):.3g} m', frozen, nis, weights,
                                jump=(dx, dy))
        return self._reject('gate', f'normalised innovation squared {nis:.3g} exceeds '
                            f'{self._gate:.3g}', frozen, nis, weights)

    def _advance(self, filt, duration, z, held, frozen):
        """
        Predict one filter over ``duration`` and fuse ``z`` unless it fails the gate.

        :return: ``(accepted, nis, log_likelihood)``: the normalised innovation squared and
            the Gaussian log-likelihood of the innovation (without the constant), with the
            innovation capped at the gate so that one outlier weighs a bounded amount
        """
        speed, gamma_rate = held
        filt.propagate((duration, speed, gamma_rate, self.settings.max_substep,
                        self._density[frozen]))
        innovation = z - filt.x[:MEASUREMENT_SIZE, 0]           # residual(), inlined
        innovation[THETA] = wrap(float(innovation[THETA]))
        nis, log_determinant = gate_terms(filt.P, self._noise, innovation)
        log_likelihood = -0.5 * (min(nis, self._gate) + log_determinant)
        if not nis <= self._gate:
            filt.P = 0.5 * (filt.P + filt.P.T)
            return False, nis, log_likelihood
        if frozen:
            self._schmidt_update(filt, innovation, np.linalg.inv(filt.P[:4, :4] + filt.R))
        else:
            filt.fuse(innovation)
        self._tie(filt)
        filt.x[THETA, 0] = wrap(float(filt.x[THETA, 0]))
        filt.P = 0.5 * (filt.P + filt.P.T)
        return True, nis, log_likelihood

    def _localisation_jump(self, z):
        """
        Return the jump of the localisation at a fix the gate rejected right after one it took.

        A jump is a fix that moved further since the last one taken than the filter moved from
        its estimate there, by more than the gate allows against the noise of two fixes
        (``2 R`` of the position): a slip step or a drift moves the fixes a few centimetres a
        period away from the prediction, a glitch its whole offset at once. The jump is then
        the fix less the prediction (the offset the next fixes share); else ``None`` (an
        outlier, or a drift the filter has not followed).
        """
        fix, estimate = self._last_taken
        predicted = self._filter.x[POSITION, 0]
        if self._is_jump((z[POSITION] - fix) - (predicted - estimate)):
            return z[POSITION] - predicted
        return None

    def _glitch_jump(self, z, accepted, after_accepted):
        """
        Return the jump of a glitch that the fix ``z`` fits less, else ``None``.

        A localisation glitch shifts every fix it spans by one offset, which the first fix the
        gate rejects measures against the prediction (:meth:`_localisation_jump`). While it
        lasts, a fix the gate rejects that fits the prediction less that offset is a fix of the
        glitch: the filter fuses none of them (the offset is known only to the noise of one
        fix, and fused at 50 Hz it would pull the track), but ``odometry/gated`` gives the fix
        less the jump (:func:`~lhd_smpc.estimation.estimate.gated_pose`), which moves as the
        vehicle does, where the prediction alone would miss a slip step under the glitch.

        :param accepted: whether the main filter, predicted to ``z``'s stamp, fused ``z``
            (if not, its state and covariance are the prediction)
        :param after_accepted: whether it fused the fix before
        """
        filt = self._filter
        if accepted:
            self._jump_offset = None
            self._last_taken = (z[POSITION].copy(), filt.x[POSITION, 0].copy())
            return None
        if self._jump_offset is None:
            if after_accepted:
                self._jump_offset = self._localisation_jump(z)
            return None
        innovation = z - filt.x[:MEASUREMENT_SIZE, 0]
        innovation[POSITION] -= self._jump_offset
        innovation[THETA] = wrap(float(innovation[THETA]))
        if gate_terms(filt.P, self._noise, innovation)[0] <= self._gate:
            return self._jump_offset
        return None

    def _is_jump(self, moved):
        """Whether a position change ``moved`` is beyond the gate against two fixes' noise."""
        return float(np.sum(np.square(moved) / (2.0 * self._noise[POSITION]))) > self._gate

    def _advance_held(self, duration, z, held, frozen, main_accepted):
        """
        Predict the track from before a gate-timeout re-initialisation; return to it if it fits.

        The held track is predicted (and fuses ``z`` if ``z`` passes its own gate) for
        ``HELD_LIFETIME`` times ``gate_timeout`` after the re-initialisation, then dropped.
        When the main filter gated ``z`` out and the held track took it, the jump the filter
        was re-initialised to was a glitch that outlasted the timeout: the held track becomes
        the main filter again (the change hypotheses start over). When both took ``z`` the
        tracks agree: the held one is dropped.

        :return: whether the filter returned to the held track
        """
        start, state, covariance = self._held
        engine = self._engine
        engine.x, engine.P = state, covariance
        fits, self._held_nis, _ = self._advance(engine, duration, z, held, frozen)
        if main_accepted and fits or \
                self.stamp - start > HELD_LIFETIME * self.settings.gate_timeout:
            self._held = None
            return False
        if not fits or main_accepted:
            self._held = (start, engine.x.copy(), engine.P.copy())
            return False
        self._filter.x, self._filter.P = engine.x.copy(), engine.P.copy()
        self._held = None
        self._jump_offset = None
        self._last_taken = (z[POSITION].copy(), engine.x[POSITION, 0].copy())
        self._clear_bank()
        self._change_probability = 0.0
        self._last_accepted = self.stamp
        self.reacquired += 1
        return True

    # -- the bank of change hypotheses ---------------------------------------------------------

    def _clear_bank(self):
        self._bank.clear()
        self._clear_trigger()

    def _propagate_bank(self, duration, held, frozen):
        """
        Drop the expired hypotheses; predict the main filter and the rest in one batch.

        :return: ``(rows, states, F)``: the bank rows of ``[main, hypothesis 1, ...]``
            (:meth:`HypothesisBank.with_main`) and their :func:`transition_batch`, or ``None``
            when no vectorised bank is running (the main filter then predicts alone)
        """
        settings = self.settings
        bank = self._bank
        if frozen or settings.change_rate <= 0.0:
            bank.clear()
            return None
        bank.drop_older(self.stamp, settings.change_window)
        if not len(bank) or self.bank != 'vectorised':
            return None
        rows = bank.with_main(self._filter.x[:, 0], self._filter.P)
        speed, gamma_rate = held
        return (rows,) + transition_batch(bank.states[rows], duration, speed, gamma_rate,
                                          self.params, settings.max_substep)

    def _fuse_bank(self, duration, z, propagated):
        """
        Fuse ``z`` into the main filter and the hypotheses together (:meth:`HypothesisBank.fuse`).

        The main filter's update is its own (``_Filter.fuse``: gate, Joseph form, the tied
        model, the heading wrapped after), batched with the hypotheses'.

        :param propagated: what :meth:`_propagate_bank` returned
        :return: ``(accepted, nis, evidence)``: the main filter's gate decision and normalised
            innovation squared, and the log-likelihood ratios of the hypotheses against it
        """
        rows, states, jacobians = propagated
        bank = self._bank
        log_likelihoods, nis, accepted = bank.fuse(
            rows, duration, z, states, jacobians, self._density[False], self._filter.R,
            self._gate, self.settings.slip_model == 'tied')
        state = bank.states[rows.start].copy()
        state[THETA] = wrap(float(state[THETA]))
        self._filter.x = state.reshape(STATE_SIZE, 1)
        self._filter.P = bank.covariances[rows.start].copy()
        return bool(accepted[0]), float(nis[0]), log_likelihoods[1:] - log_likelihoods[0]

    def _update_hypotheses(self, duration, frozen, evidence, newest=None):
        """
        Weigh the change hypotheses on their ``evidence``; take a change over when probable.

        Hypotheses still fresh after an alternative onset was taken over were started from the
        main filter before it; their log odds are re-referenced all the same. While frozen
        (speed below ``min_speed``) the bank is cleared, the alternative onsets with it.

        :param evidence: the log-likelihood ratios of the hypotheses' innovations against the
            main filter's, ``None`` without hypotheses
        :param newest: the start of the newest hypothesis if the bank holds none (a bank
            rebuilt: :mod:`~lhd_smpc.estimation.trigger`), kept as ``_newest_before``
        :return: the weights of [main filter, hypotheses] (``HypothesisBank.weights``, the newest
            hypothesis added if one was started), or ``None`` without a bank
        """
        settings = self.settings
        bank = self._bank
        if frozen or settings.change_rate <= 0.0:
            self._change_probability = 0.0
            return None
        if evidence is not None:
            bank.log_odds[bank.rows()] += evidence
        weights = bank.weights()
        fresh = bank.fresh[bank.rows()].tolist()
        new_change = bank.new_change(weights)
        # A new change, or an alternative onset more probable than the main filter's.
        if new_change >= settings.change_probability:
            weights = self._take_over(weights, [i for i, new in enumerate(fresh) if new])
            new_change = bank.new_change(weights)
        elif not all(fresh) and max(weight for weight, new in zip(weights[1:], fresh)
                                    if not new) > weights[0]:
            weights = self._take_over(weights, [i for i, new in enumerate(fresh) if not new])
            new_change = bank.new_change(weights)
        self._change_probability = new_change
        self._newest_before = bank.newest(newest)
        log_odds = bank.start(self.stamp, self._filter.x[:, 0], self._filter.P, self._jump,
                              settings.change_rate, settings.change_interval, duration, newest)
        if log_odds is None:
            return weights
        # The weights with the newest row: its odds are against the main filter's weight.
        added = weights[0] * math.exp(log_odds)
        return [weight / (1.0 + added) for weight in weights + [added]]

    def _take_over(self, weights, candidates):
        """
        Make the most probable of the ``candidates`` (bank row offsets) the main filter.

        A fresh hypothesis is taken over when a new change is probable (``change_probability``):
        the main filter's "no change" and the alternative onsets of the previous change are
        dropped, the other fresh hypotheses stay as alternative onsets of this change. An
        alternative onset is taken over when it is more probable than the main filter's; the
        main filter then becomes an alternative itself. The log odds are re-referenced to the
        new main filter either way. Keeping the alternatives (instead of collapsing the
        mixture into one Gaussian) keeps what the data say about the onset: the estimate
        converges as a filter told the onset would.

        :return: the weights of [new main filter, remaining hypotheses]
        """
        bank = self._bank
        offset = max(candidates, key=weights[1:].__getitem__)   # the first of the heaviest
        main = (self._onset, self._filter.x[:, 0].copy(), self._filter.P.copy())
        self._onset, state, covariance, log_odds, new_change = bank.take(offset)
        self._filter.x = state.reshape(-1, 1)
        self._filter.x[THETA, 0] = wrap(float(self._filter.x[THETA, 0]))
        self._filter.P = covariance
        self._tie(self._filter)
        if new_change:
            self.changes += 1
        elif self.stamp - main[0] <= ALTERNATIVE_LIFETIME * self.settings.change_window:
            # The old main filter stays as an alternative onset while one would.
            bank.insert(main[0], main[1], main[2], -log_odds, False)
        return bank.weights()

    def _advance_filters(self, duration, z, held):
        """Advance each hypothesis through the filterpy engine (the reference bank)."""
        engine = self._engine
        bank = self._bank
        log_likelihoods = np.empty(len(bank))
        for index, row in enumerate(range(bank.first, bank.last)):
            engine.x = bank.states[row].reshape(-1, 1).copy()
            engine.P = bank.covariances[row].copy()
            _, _, log_likelihoods[index] = self._advance(engine, duration, z, held, False)
            bank.states[row] = engine.x[:, 0]
            bank.covariances[row] = engine.P
        return log_likelihoods

    def _schmidt_update(self, filt, innovation, inverse):
        """Fuse into the pose only: slip gain zero, covariance by the Joseph form (any gain)."""
        gain = filt.P @ H.T @ inverse
        gain[SLIP, :] = 0.0
        filt.x = filt.x + (gain @ innovation).reshape(-1, 1)
        factor = np.eye(STATE_SIZE) - gain @ H
        filt.P = factor @ filt.P @ factor.T + gain @ filt.R @ gain.T

    def _tie(self, filt):
        """In the tied model keep ``alpha = beta`` and their covariance rows equal."""
        if self.settings.slip_model != 'tied':
            return
        tie_rows(filt.x.T, filt.P[None], np.ones(1, dtype=bool))

    def _initialise(self, stamp, z):
        state = np.empty(STATE_SIZE)
        state[POSE] = z
        state[THETA] = wrap_angle(float(z[THETA]))
        state[ALPHA], state[BETA] = self._initial_slip
        covariance = np.zeros((STATE_SIZE, STATE_SIZE))
        covariance[POSE, POSE] = self.settings.measurement_covariance
        covariance[SLIP, SLIP] = self.settings.initial_slip_covariance()
        self._set(stamp, state, covariance)

    def _reinitialise_pose(self, stamp, z):
        """Pose from ``z``; slip kept, its covariance widened to at least the initial one."""
        state = self._filter.x[:, 0].copy()
        state[POSE] = z
        state[THETA] = wrap_angle(float(z[THETA]))
        covariance = np.zeros((STATE_SIZE, STATE_SIZE))
        covariance[POSE, POSE] = self.settings.measurement_covariance
        slip = self._filter.P[SLIP, SLIP]
        initial = self.settings.initial_slip_covariance()
        covariance[SLIP, SLIP] = initial if np.trace(slip) < np.trace(initial) else slip
        self._set(stamp, state, covariance)
        self.reinitialised += 1

    def _set(self, stamp, state, covariance):
        self._filter.x = state.reshape(STATE_SIZE, 1)
        self._filter.P = covariance
        self._last_taken = (state[POSITION].copy(), state[POSITION].copy())
        self.stamp = stamp
        self._last_accepted = stamp
        self._held = None
        self._jump_offset = None
        self._clear_bank()
        self._change_probability = 0.0

    def _estimate(self, accepted, frozen, reason='', nis=math.nan, weights=None, jump=None):
        """Return the estimate; ``weights``: the bank's current weights, if known."""
        if len(self._bank):
            # The mean of the more probable of "a new change" and "no new change" (module
            # docstring); the covariance of the whole mixture about it.
            if weights is None:
                weights = self._bank.weights()
            # On Python floats (a few rows: cheaper than numpy's calls).
            main, *rows = weights
            fresh = self._bank.fresh[self._bank.rows()].tolist()
            new_change = math.fsum(weight for weight, new in zip(rows, fresh) if new)
            if new_change >= 0.5:
                decided = [0.0] + [weight / new_change if new else 0.0
                                   for weight, new in zip(rows, fresh)]
            else:
                rest = 1.0 - new_change
                decided = [main / rest] + [0.0 if new else weight / rest
                                           for weight, new in zip(rows, fresh)]
            state, covariance = self._bank.mixture(weights, self._filter.x[:, 0],
                                                   self._filter.P, decided)
        else:
            state, covariance = self.x, self.P
        return SlipEstimate(
            stamp=self.stamp, alpha=float(state[ALPHA]), beta=float(state[BETA]),
            covariance=covariance[SLIP, SLIP].copy(), state=state, state_covariance=covariance,
            accepted=accepted, frozen=frozen, reason=reason, nis=nis,
            rejected=dict(self.rejected), reinitialised=self.reinitialised,
            reacquired=self.reacquired,
            change_probability=self._change_probability, changes=self.changes, jump=jump)

    def _reject(self, kind, reason, frozen=False, nis=math.nan, weights=None, jump=None):
        """Count a rejection; return the estimate as it stands (``None`` before the first)."""
        self.rejected[kind] += 1
        if not self.initialised:
            return None
        return self._estimate(False, frozen, f'{kind}: {reason}', nis, weights, jump)
