"""
A reference for step detection: the exact posterior mean of a slip step whose onset is unknown.

A step ``delta`` of both slip angles at once (``alpha = beta``, the paper's steps) leaves the
yaw rate as it was (eq. 14 depends on ``beta - alpha`` only), so the heading says nothing
about it; only the position track shows it, as a lateral drift ``v delta`` away from the
track the old slip predicts (eqs. 9, 10). Over the few seconds that matter that offset is

    ``y_k = y_0 + c_0 (t_k - t_0) + v delta (t_k - tau)_+ + e_k``,  ``e_k ~ N(0, sigma²)``

with ``y_0`` and ``c_0 = v (beta error)`` what the filter did not know before the step (its lateral
position and slip uncertainty), ``delta ~ N(0, slip_jump_std²)``, and the onset ``tau`` either told
or unknown: no step, or one at any instant of a fine grid with the prior density ``change_rate``,
as :class:`lhd_smpc.estimation.ekf.SlipEKF` assumes. For each onset the model is linear in ``(y_0,
c_0, v delta)``, so the posterior under the grid prior is exact: a Bayesian linear regression per
onset, weighted by its marginal likelihood (:func:`slope_estimates`). Its posterior mean of the
slip after the step is the minimum mean square error estimate under that prior (on average over
step sizes and onsets). The settling figure of :mod:`lhd_smpc.tools.benchmarks.ekf` applied to it,
and to the EKF on the circle with the same steps, shows how far the EKF is from it. It is a
reference, not a proven bound: the settling figure is not the mean square error, and another
detector could settle some steps sooner.

It is told the heading exactly, its drift before the step is constant, and the along-track
speed, which changes by ``v (1 - cos delta)`` (second order), is left out.
``python -m lhd_smpc.tools.benchmarks ekf_limit`` prints the table.
"""

from dataclasses import dataclass
import math
from typing import Optional

from lhd_smpc.estimation.process import THETA
from lhd_smpc.estimation.settings import EkfSettings
from lhd_smpc.tools.benchmarks.ekf import circle_run, settle_time
import numpy as np

# The paper's steps between its three slip sets: (before, after) [rad].
STEPS = ((0.01, 0.03), (0.03, 0.07), (0.01, 0.07))
TOLERANCE, HOLD, LIMIT = 0.005, 3.0, 2.0   # settle band [rad], hold [s], target [s]


@dataclass(frozen=True)
class Prior:
    """
    What the estimator knows before the step.

    :param offset_std: lateral position uncertainty [m]
    :param slip_std: slip uncertainty, as a course error [rad]
    :param onset_known: the estimator is told the step instant
    :param correlation: correlation of the two errors [-]
    """

    offset_std: float
    slip_std: float
    onset_known: bool = False
    correlation: float = 0.0

    def covariance(self, speed):
        """Return the 2 x 2 prior covariance of ``(y_0, c_0)`` [m², m²/s]."""
        drift = speed * self.slip_std
        cross = self.correlation * self.offset_std * drift
        return np.array(((self.offset_std ** 2, cross), (cross, drift ** 2)))


def slope_estimates(t, y, speed, sigma, prior, jump_std, change_rate, onset=0.0, grid=0.01):
    """
    Return the posterior mean of the drift rate after each measurement.

    :param t: measurement times (n,), increasing [s]; the first is ``t_0``
    :param y: lateral offsets (n,) [m]
    :param speed: ``v`` [m/s]
    :param sigma: measurement noise of ``y`` [m]
    :param prior: :class:`Prior`
    :param jump_std: standard deviation of the step [rad]
    :param change_rate: prior density of the onset [1/s] (unknown onset only; > 0)
    :param onset: the step instant, used if ``prior.onset_known`` [s]
    :param grid: spacing of the onset hypotheses [s]
    :return: ``E[c_0 + v delta (t_n > tau)]`` given ``y_0 .. y_n``, for each ``n`` (n,) [m/s]
    :raises ValueError: naming ``t`` (not increasing, not one per offset) or ``change_rate``
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or t.shape != y.shape or t.size < 2 or np.any(np.diff(t) <= 0.0):
        raise ValueError('t: expected increasing times, one per offset in y')
    if not prior.onset_known and not 0.0 < change_rate * (t[-1] - t[0]) < 1.0:
        raise ValueError(f'change_rate: a step within the series must be possible and less '
                         f'probable than not, got {change_rate!r} over {t[-1] - t[0]:.3g} s')
    # Times from the first measurement, so that epoch stamps keep their precision.
    s = t - t[0]
    # Prefix sums over k <= n of 1, s, s², y, s y.
    sums = {name: np.cumsum(values) for name, values in (
        ('1', np.ones_like(s)), ('s', s), ('ss', s * s), ('y', y), ('sy', s * y))}
    precision = np.zeros((3, 3))
    precision[:2, :2] = np.linalg.inv(prior.covariance(speed))
    precision[2, 2] = (speed * jump_std) ** -2
    # Without a step: regression on (1, s); the estimate is its slope.
    gram = np.empty((t.size, 2, 2))
    gram[:, 0, 0] = sums['1']
    gram[:, 0, 1] = gram[:, 1, 0] = sums['s']
    gram[:, 1, 1] = sums['ss']
    moment = np.stack((sums['y'], sums['sy']), axis=-1)
    post = gram / sigma ** 2 + precision[:2, :2]
    rhs = moment / sigma ** 2
    mean = np.linalg.solve(post, rhs[..., None])[..., 0]
    if not prior.onset_known:
        log_evidence = 0.5 * (np.einsum('ni,ni->n', rhs, mean) - np.linalg.slogdet(post)[1])
    # Onsets, like the times, from the first measurement.
    onsets = np.array([onset - t[0]]) if prior.onset_known else np.arange(0.0, s[-1], grid)
    # Tail sums over s_k > tau, k <= n: prefix(n) - prefix(first after tau - 1).
    first = np.searchsorted(s, onsets, side='right')                     # (m,)

    def tail(name):
        values = sums[name]
        before = np.where(first > 0, values[np.maximum(first - 1, 0)], 0.0)   # (m,)
        return values[:, None] - before[None, :]                              # (n, m)

    count, s1, s2, y1, sy = (tail(name) for name in ('1', 's', 'ss', 'y', 'sy'))
    tau = onsets[None, :]
    phi = s1 - tau * count                                 # sum (s - tau)
    phi2 = s2 - 2.0 * tau * s1 + tau * tau * count         # sum (s - tau)²
    s_phi = s2 - tau * s1                                  # sum s (s - tau)
    phi_y = sy - tau * y1                                  # sum (s - tau) y
    full = np.empty(phi.shape + (3, 3))
    full[..., :2, :2] = gram[:, None]
    full[..., 0, 2] = full[..., 2, 0] = phi
    full[..., 1, 2] = full[..., 2, 1] = s_phi
    full[..., 2, 2] = phi2
    full = full / sigma ** 2 + precision
    full_rhs = np.concatenate((np.broadcast_to(moment[:, None], phi.shape + (2,)),
                               phi_y[..., None]), axis=-1) / sigma ** 2
    full_mean = np.linalg.solve(full, full_rhs[..., None])[..., 0]     # (n, m, 3)
    slope = full_mean[..., 1] + full_mean[..., 2]
    if prior.onset_known:
        return np.where(t > onset, slope[:, 0], mean[:, 1])
    # Marginal likelihoods; the step's extra prior factor (v jump_std)^-1 and the prior mass.
    log_step = (0.5 * (np.einsum('nmi,nmi->nm', full_rhs, full_mean)
                       - np.linalg.slogdet(full)[1])
                - math.log(speed * jump_std) + math.log(change_rate * grid))
    started = count > 0                        # an onset not yet passed is "no step so far"
    log_step = np.where(started, log_step, -np.inf)
    log_none = log_evidence + np.log1p(-change_rate * np.clip(s, 0.0, None))
    top = np.maximum(log_step.max(axis=1), log_none)
    weights = np.exp(log_step - top[:, None])
    weight_none = np.exp(log_none - top)
    total = weights.sum(axis=1) + weight_none
    return (np.einsum('nm,nm->n', weights, np.where(started, slope, 0.0))
            + weight_none * mean[:, 1]) / total


def settle_fraction(prior, delta, trials, speed=2.0, sigma=0.02, rate=50.0,
                    settings=EkfSettings(), seed=0):
    """
    Simulate ``trials`` steps of ``delta`` at ``t = 0`` and settle the Bayes estimate.

    The measurements start 1 s before the step, at a random phase of the sampling; ``y_0`` and
    ``c_0`` are drawn from the prior (so it is true), the noise is white.

    :return: the settle times (trials,) [s]
    """
    rng = np.random.default_rng(seed)
    settles = np.empty(trials)
    for trial in range(trials):
        t = np.arange(-1.0, LIMIT + HOLD + 0.2, 1.0 / rate) + rng.uniform(0.0, 1.0 / rate)
        y_0, c_0 = rng.multivariate_normal(np.zeros(2), prior.covariance(speed))
        y = (y_0 + c_0 * (t - t[0]) + speed * delta * np.clip(t, 0.0, None)
             + rng.normal(0.0, sigma, t.size))
        slope = slope_estimates(t, y, speed, sigma, prior, settings.slip_jump_std,
                                settings.change_rate)
        after = t > 0.0
        error = np.abs(slope[after] - (c_0 + speed * delta)) / speed
        settles[trial] = settle_time(t[after], error, TOLERANCE, HOLD)
    return settles


def ekf_settle(before, after, trials, warmup=20.0, settings=EkfSettings(), seed=0):
    """Settle times of :class:`SlipEKF` on the circle at 50 Hz, one step per trial."""
    settles = np.empty(trials)
    for trial in range(trials):
        run = circle_run(measurement_period=0.02, jitter=0.2, seed=seed + trial,
                         schedule=((0.0, warmup), (before, after)),
                         duration=warmup + LIMIT + HOLD + 0.2, settings=settings)
        later = run.t >= warmup
        settles[trial] = settle_time(run.t[later] - warmup,
                                     np.abs(run.beta_hat - run.beta)[later], TOLERANCE, HOLD)
    return settles


def steady_prior(settings=EkfSettings(), seed=0, duration=60.0) -> Prior:
    """
    Return the EKF's own uncertainty after a minute of constant slip (0.01 rad) at 50 Hz.

    That of its main filter (``SlipEKF.P``), without the spread of the step hypotheses.
    """
    run = circle_run(measurement_period=0.02, jitter=0.2, seed=seed, schedule=((0.0,), (0.01,)),
                     duration=duration, settings=settings)
    covariance = run.main_covariance
    # Lateral: along the normal of the filter's last heading.
    heading = run.main_state[THETA]
    normal = np.array((-math.sin(heading), math.cos(heading)))
    offset_variance = float(normal @ covariance[:2, :2] @ normal)
    cross = float(normal @ covariance[:2, 5])
    return Prior(offset_std=math.sqrt(offset_variance), slip_std=math.sqrt(covariance[5, 5]),
                 correlation=cross / math.sqrt(offset_variance * covariance[5, 5]))


def _row(settles):
    return (f'{np.mean(settles <= LIMIT):.3f} ({np.sum(settles <= LIMIT)}/{settles.size}), '
            f'mean {np.mean(settles):.2f} s')


def main(trials: Optional[int] = None):
    """Print the fraction of steps settled within 2 s: the exact posterior against the EKF."""
    trials = 200 if trials is None else trials
    ekf_prior = steady_prior()
    known = Prior(offset_std=1e-6, slip_std=1e-6)
    print(f'{trials} steps per cell at t = 0 (random sampling phase); 50 Hz, lateral noise '
          f'0.02 m, v = 2 m/s; settled = |beta_hat - beta| <= {TOLERANCE} rad from then on for '
          f'{HOLD:.0f} s; cells: fraction settled within {LIMIT:.0f} s (count), mean settle. '
          'Bayes: the exact posterior mean of the lateral-drift model (module docstring), '
          f'step prior and onset rate as SlipEKF ({EkfSettings().slip_jump_std} rad, '
          f'{EkfSettings().change_rate}/s); "EKF prior": the lateral and slip uncertainty of '
          f'the main filter of SlipEKF after 60 s of constant slip '
          f'({ekf_prior.offset_std * 1000:.1f} mm, {ekf_prior.slip_std:.4f} rad, correlation '
          f'{ekf_prior.correlation:.2f}; its heading uncertainty left out). SlipEKF: the circle '
          f'of the ekf benchmark, 20 s of constant slip then the step, seeds 0 .. '
          f'{trials - 1}.\n')
    print('| step [rad] | Bayes, onset told, EKF prior | Bayes, onset unknown, pose and slip '
          'known before | Bayes, onset unknown, EKF prior | SlipEKF (defaults) |')
    print('|---|---|---|---|---|')
    for before, after in STEPS:
        delta = after - before
        told = Prior(ekf_prior.offset_std, ekf_prior.slip_std, True, ekf_prior.correlation)
        cells = [settle_fraction(told, delta, trials),
                 settle_fraction(known, delta, trials),
                 settle_fraction(ekf_prior, delta, trials),
                 ekf_settle(before, after, trials)]
        print(f'| {before} -> {after} | ' + ' | '.join(_row(c) for c in cells) + ' |',
              flush=True)
