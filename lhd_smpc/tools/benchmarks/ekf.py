"""
Slip EKF on the paper's scenario: accuracy figures and the time per filter step.

The plant is :func:`lhd_smpc.vehicle.integrate` on the paper's closed circle (radius 10 m,
v = 2 m/s), driven by the steady articulation of the circle plus a proportional correction;
the slip steps between the paper's three sets and the measurement noise are drawn from a seeded
``numpy.random.Generator``. ``python -m lhd_smpc.tools.benchmarks ekf`` prints the table.
"""

from dataclasses import dataclass, field
import math
import time
from typing import Sequence, Tuple

from lhd_smpc.estimation.ekf import SlipEKF
from lhd_smpc.estimation.settings import EkfSettings
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.slip import paper_harsh_switching
from lhd_smpc.tools.benchmarks.imm import ImmSlipEstimator, PlainEkf
from lhd_smpc.vehicle import integrate, steady_articulation, VehicleParams
import numpy as np

# Values inside the paper's three slip sets |beta| in [0, 0.02], (0.02, 0.04], (0.04, 0.09].
SLIP_SETS = ((0.005, 0.015), (0.025, 0.035), (0.05, 0.08))
# The paper's Fig. 7 "harsh switching": (times, betas), a step every 50 s over 400 s.
PAPER_SCHEDULE = tuple(paper_harsh_switching()[key] for key in ('times', 'beta'))


@dataclass(frozen=True)
class Noise:
    """Standard deviations of the white measurement noise [m, rad, rad]."""

    position: float = 0.02
    heading: float = 0.005
    articulation: float = 0.002


@dataclass
class Run:
    """Time series of one scenario run (one row per measurement)."""

    t: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    alpha_hat: np.ndarray
    beta_hat: np.ndarray
    alpha_std: np.ndarray
    beta_std: np.ndarray
    accepted: np.ndarray
    step_times: Tuple[float, ...]
    seconds_per_step: np.ndarray
    lateral: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # State and covariance of the main filter at the end (SlipEKF.x, SlipEKF.P).
    main_state: np.ndarray = field(default_factory=lambda: np.zeros(6))
    main_covariance: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))


def slip_steps(rng, count, segment, first_set=0):
    """
    Draw a piecewise-constant slip schedule that visits the three slip sets in turn.

    Each segment's set differs from the previous one (randomly chosen) and its value is uniform
    inside the set; returns ``(times (count,), values (count,))`` with ``times[0] = 0``.
    """
    sets = [first_set]
    for _ in range(count - 1):
        sets.append(int(rng.choice([i for i in range(3) if i != sets[-1]])))
    values = np.array([rng.uniform(*SLIP_SETS[i]) for i in sets])
    return np.arange(count) * float(segment), values


def circle_run(measurement_period=0.2, duration=100.0, seed=1, schedule=None, alpha_ratio=1.0,
               noise=Noise(), jitter=0.0, settings=EkfSettings(), params=VehicleParams(),
               radius=10.0, control_period=0.2, segment=20.0, told=False, bank='vectorised',
               estimator=None):
    """
    Drive the closed circle under slip steps and run the EKF on the noisy measurements.

    :param measurement_period: mean time between measurements [s] (0.2: the lockstep rate)
    :param seed: seed of the generator for the schedule, the noise and the jitter
    :param schedule: ``(times, betas)`` of the slip steps, or ``None`` to draw one
    :param alpha_ratio: ``alpha = alpha_ratio * beta`` (1: the paper's ``alpha = beta``)
    :param jitter: measurement times jitter uniformly by up to this fraction of the period
    :param told: tell the filter the step instants (:meth:`SlipEKF.notify_change` at the
        first measurement after each step): a bound on what any step detection can reach
    :param bank: the filter's bank of change hypotheses (``'vectorised'`` or ``'filters'``)
    :param estimator: instead of the SlipEKF, ``estimator(params, settings,
        measurement_period)`` (:class:`~lhd_smpc.tools.benchmarks.imm.ImmSlipEstimator`)
    :return: :class:`Run`
    """
    rng = np.random.default_rng(seed)
    if schedule is None:
        schedule = slip_steps(rng, int(math.ceil(duration / segment)), segment)
    times, betas = (np.asarray(a, dtype=float) for a in schedule)
    curvature = 1.0 / radius
    speed = params.speed

    def slip_at(t):
        beta = float(betas[np.searchsorted(times, t, side='right') - 1])
        return alpha_ratio * beta, beta

    alpha0, beta0 = slip_at(0.0)
    gamma0 = float(steady_articulation(curvature, alpha0, beta0, params))
    state = np.array((0.0, 0.0, -beta0, gamma0))
    center = np.array((0.0, radius))
    ekf = SlipEKF(params, settings, bank=bank) if estimator is None else \
        estimator(params, settings, measurement_period)
    # Measurement instants: regular, or jittered, inside each control period.
    period = measurement_period
    count = int(round(duration / period))
    steps = period * (1.0 + jitter * rng.uniform(-1.0, 1.0, count)) if jitter else None
    stamps = (np.cumsum(steps) if jitter else period * np.arange(1, count + 1)).tolist()
    control_times = np.arange(0.0, duration, control_period)
    rows = []
    clock = 0.0
    command = 0.0
    next_control = 0
    for stamp in [0.0] + [s for s in stamps if s <= duration]:
        # Advance the plant to the stamp, changing the command at control instants.
        applied_total = 0.0
        start = clock
        while clock < stamp - 1e-12:
            if next_control < len(control_times) and control_times[next_control] <= clock + 1e-12:
                command = _steering(state, center, radius, curvature, params, control_period)
                next_control += 1
            until = stamp
            if next_control < len(control_times):
                until = min(until, control_times[next_control])
            alpha, beta = slip_at(clock)
            # A slip step inside the interval splits it.
            later = times[times > clock + 1e-12]
            if later.size:
                until = min(until, float(later[0]))
            state, applied = integrate(state, speed, command, alpha, beta, until - clock, params)
            applied_total += applied * (until - clock)
            clock = until
        rate = applied_total / (stamp - start) if stamp > start else 0.0
        z = state + rng.normal(0.0, 1.0, 4) * (noise.position, noise.position, noise.heading,
                                               noise.articulation)
        z[2] = wrap_angle(float(z[2]))
        begin = time.perf_counter()
        if told and np.any((times > start) & (times <= stamp)):
            ekf.notify_change()
        estimate = ekf.step(stamp, z, speed, rate)
        elapsed = time.perf_counter() - begin
        alpha, beta = slip_at(stamp - 1e-9 if stamp > 0.0 else 0.0)
        sigma_alpha, sigma_beta = estimate.std
        lateral = float(np.hypot(*(state[:2] - center)) - radius)
        rows.append((stamp, alpha, beta, estimate.alpha, estimate.beta, sigma_alpha, sigma_beta,
                     estimate.accepted, elapsed, lateral))
    data = np.array(rows, dtype=float)
    return Run(t=data[:, 0], alpha=data[:, 1], beta=data[:, 2], alpha_hat=data[:, 3],
               beta_hat=data[:, 4], alpha_std=data[:, 5], beta_std=data[:, 6],
               accepted=data[:, 7].astype(bool), step_times=tuple(times[1:]),
               seconds_per_step=data[1:, 8], lateral=data[:, 9],
               main_state=ekf.x, main_covariance=ekf.P)


def _steering(state, center, radius, curvature, params, control_period):
    """
    Steady articulation of the circle (at zero slip) plus a correction of distance and heading.

    The driver knows nothing of the slip: it steers on the true pose only, so a slip step
    shows in the track as it would under a slip-blind controller.
    """
    x, y, theta, gamma = state
    offset = np.array((x, y)) - center
    distance = float(np.hypot(*offset))
    tangent = math.atan2(offset[1], offset[0]) + 0.5 * math.pi
    heading_error = wrap_angle(theta - tangent)
    target = (float(steady_articulation(curvature, 0.0, 0.0, params))
              + 0.3 * (distance - radius) - 0.8 * heading_error)
    target = min(max(target, params.gamma_min), params.gamma_max)
    rate = (target - gamma) / (2.0 * control_period)
    return min(max(rate, -params.gamma_rate_max), params.gamma_rate_max)


@dataclass(frozen=True)
class Metrics:
    """Accuracy figures of one run."""

    rms_beta: float          # RMS of beta_hat - beta over t >= warmup, every sample
    rms_beta_steady: float   # the same without the `window` seconds after each slip step
    rms_alpha_steady: float  # alpha likewise
    settle: Tuple[float, ...]  # per step: time until |error| <= tol holds for `hold` seconds
    coverage: float          # fraction with |beta_hat - beta| <= 3 sigma, t >= warmup
    coverage_steady: float   # the same outside the windows after the steps
    coverage_alpha: float    # alpha, t >= warmup
    accepted: float          # fraction of measurements fused


def settle_time(t, error, tolerance, hold):
    """
    Return the first ``t`` from which ``error <= tolerance`` holds for ``hold`` seconds.

    ``hold`` is cut at the end of the series; ``inf`` if the error never settles.
    """
    outside = error > tolerance
    for index in range(t.size):
        if outside[index]:
            continue
        window = (t >= t[index]) & (t <= t[index] + hold)
        if not np.any(outside[window]):
            return float(t[index])
    return math.inf


def metrics(run: Run, warmup=5.0, tolerance=0.005, window=2.0, hold=3.0):
    """
    Compute :class:`Metrics` of a run.

    :param warmup: the first seconds left out (initial convergence)
    :param tolerance: the settling band on ``|beta_hat - beta|`` [rad]
    :param window: seconds after each step left out of the steady figures
    :param hold: the error must stay in the band this long to count as settled [s]
    """
    after = run.t >= warmup
    steady = after.copy()
    for step in run.step_times:
        steady &= ~((run.t >= step) & (run.t < step + window))
    error = run.beta_hat - run.beta
    error_alpha = run.alpha_hat - run.alpha
    inside = np.abs(error) <= 3.0 * run.beta_std
    inside_alpha = np.abs(error_alpha) <= 3.0 * run.alpha_std
    bounds = list(run.step_times) + [math.inf]
    settle = []
    for step, end in zip(bounds[:-1], bounds[1:]):
        segment = (run.t >= step) & (run.t < end)
        settle.append(settle_time(run.t[segment] - step, np.abs(error[segment]), tolerance, hold))
    return Metrics(
        rms_beta=float(np.sqrt(np.mean(error[after] ** 2))),
        rms_beta_steady=float(np.sqrt(np.mean(error[steady] ** 2))),
        rms_alpha_steady=float(np.sqrt(np.mean(error_alpha[steady] ** 2))),
        settle=tuple(settle), coverage=float(np.mean(inside[after])),
        coverage_steady=float(np.mean(inside[steady])),
        coverage_alpha=float(np.mean(inside_alpha[after])),
        accepted=float(np.mean(run.accepted)))


SEEDS = (1, 2, 3, 4)
PAPER = {'schedule': PAPER_SCHEDULE, 'duration': 400.0}
CASES: Sequence[Tuple[str, dict]] = (
    ('paper schedule, lockstep 5 Hz', {'measurement_period': 0.2, **PAPER}),
    ('paper schedule, real time 50 Hz (20 % jitter)',
     {'measurement_period': 0.02, 'jitter': 0.2, **PAPER}),
    ('bound: paper schedule, 50 Hz, filter told the step instants',
     {'measurement_period': 0.02, 'jitter': 0.2, 'told': True,
      'settings': EkfSettings(change_rate=0.0), **PAPER}),
    ('lockstep 5 Hz, alpha = beta', {'measurement_period': 0.2}),
    ('real time 50 Hz (20 % jitter), alpha = beta',
     {'measurement_period': 0.02, 'jitter': 0.2}),
    ('lockstep 5 Hz, alpha = beta / 2', {'measurement_period': 0.2, 'alpha_ratio': 0.5}),
    ('lockstep 5 Hz, slip model tied',
     {'measurement_period': 0.2, 'settings': EkfSettings(slip_model='tied')}),
    ('lockstep 5 Hz, alpha = beta / 2, slip model tied',
     {'measurement_period': 0.2, 'alpha_ratio': 0.5, 'settings': EkfSettings(slip_model='tied')}),
    ('lockstep 5 Hz, position noise 0.01 m',
     {'measurement_period': 0.2, 'noise': Noise(position=0.01)}),
    ('lockstep 5 Hz, steps every 50 s, 400 s',
     {'measurement_period': 0.2, 'segment': 50.0, 'duration': 400.0}),
    ('bound: 5 Hz, filter told the step instants',
     {'measurement_period': 0.2, 'told': True, 'settings': EkfSettings(change_rate=0.0)}),
    ('bound: 50 Hz, filter told the step instants',
     {'measurement_period': 0.02, 'jitter': 0.2, 'told': True,
      'settings': EkfSettings(change_rate=0.0)}),
)


def main():
    """Print the accuracy figures and the time per EKF step as Markdown tables."""
    noise = Noise()
    print(f'Circle r = 10 m, v = 2 m/s; "paper schedule": the slip of Fig. 7 (alpha = beta '
          f'stepping every 50 s through {", ".join(map(str, PAPER_SCHEDULE[1]))}), 400 s; the '
          'other cases: 100 s, slip steps every 20 s between random values inside the three '
          f'slip sets; seeds {", ".join(map(str, SEEDS))}; white noise: position '
          f'{noise.position} m, heading {noise.heading} rad, articulation '
          f'{noise.articulation} rad (unless the case says otherwise). RMS figures are means '
          'over the seeds, coverage the worst seed. "steady" leaves out the 2 s after each '
          'step; settle = time after a step until |beta_hat - beta| <= 0.005 rad holds for '
          '3 s; targets: RMS <= 0.005 rad, settle <= 2 s, 3 sigma coverage >= 0.95.\n')
    print('| case | RMS beta t >= 5 s (worst seed) | RMS beta steady | RMS alpha steady | '
          'steps settled in 2 s | worst settle [s] | 3 sigma coverage beta (steady) | '
          'coverage alpha |')
    print('|---|---|---|---|---|---|---|---|')
    for name, case in CASES:
        found = [metrics(circle_run(seed=seed, **case)) for seed in SEEDS]
        settle = np.concatenate([m.settle for m in found])
        print(f'| {name} | {np.mean([m.rms_beta for m in found]):.4f} '
              f'({max(m.rms_beta for m in found):.4f}) | '
              f'{np.mean([m.rms_beta_steady for m in found]):.4f} | '
              f'{np.mean([m.rms_alpha_steady for m in found]):.4f} | '
              f'{int(np.sum(settle <= 2.0))}/{settle.size} | {settle.max():.1f} | '
              f'{min(m.coverage for m in found):.3f} '
              f'({min(m.coverage_steady for m in found):.3f}) | '
              f'{min(m.coverage_alpha for m in found):.3f} |')
    print_bank_against_imm()
    print_step_times()


def measurements(measurement_period, duration=40.0, seed=1):
    """Return the ``(stamp, z, speed, gamma_rate)`` a :func:`circle_run` feeds its filter."""
    calls = []

    class Recorder(SlipEKF):

        def step(self, *arguments):
            calls.append(tuple(np.copy(a) if isinstance(a, np.ndarray) else a
                               for a in arguments))
            return super().step(*arguments)

    circle_run(measurement_period=measurement_period, duration=duration, seed=seed,
               estimator=lambda params, settings, _: Recorder(params, settings))
    return calls


def step_time(factory, calls, repeats=5):
    """
    Return the CPU time of one step of ``factory()`` over ``calls`` [s]: min and max over repeats.

    Thread CPU time of the whole replay, per step, so that another process on the core does not
    count; the first measurement (the initialisation) is left out.
    """
    times = []
    for _ in range(repeats):
        estimator = factory()
        estimator.step(*calls[0])
        begin = time.thread_time()
        for call in calls[1:]:
            estimator.step(*call)
        times.append((time.thread_time() - begin) / (len(calls) - 1))
    return min(times), max(times)


# Step-time target at 5 Hz [s] (issue #19).
STEP_TARGET = 1e-4


def print_step_times(repeats=7):
    """Print the time per step of the SlipEKF, its reference bank, filterpy's EKF and IMM."""
    print('\nCPU time per step (this machine, one thread; the 40 s of the 5 Hz and 50 Hz cases, '
          'replayed; the bank holding about 10 hypotheses at 5 Hz, 50 at 50 Hz; min and max over '
          f'{repeats} replays, the estimators alternating; target at 5 Hz: SlipEKF.step <= '
          f'{1e6 * STEP_TARGET:.0f} us; "filterpy EKF" is one plain filterpy '
          'ExtendedKalmanFilter with the same process model, no gate, no bank; "bank=filters" '
          'the reference bank, one filterpy filter per hypothesis):\n')
    print('| measurement rate | estimator | min [us] | max [us] | ratio to filterpy EKF |')
    print('|---|---|---|---|---|')
    settings = EkfSettings()
    estimators = (
        ('SlipEKF (default)', lambda period: SlipEKF(VehicleParams(), settings)),
        ('SlipEKF, lazy bank (change_trigger 2)',
         lambda period: SlipEKF(VehicleParams(), EkfSettings(change_trigger=2.0))),
        ('SlipEKF, change detection off',
         lambda period: SlipEKF(VehicleParams(), EkfSettings(change_rate=0.0))),
        ('SlipEKF, bank=filters',
         lambda period: SlipEKF(VehicleParams(), settings, bank='filters')),
        ('filterpy IMMEstimator (steady + jump)',
         lambda period: ImmSlipEstimator(VehicleParams(), settings, period)),
        ('filterpy EKF', lambda period: PlainEkf(VehicleParams(), settings, period)))
    for period in (0.2, 0.02):
        calls = measurements(period)
        found = {name: [] for name, _ in estimators}
        for _ in range(repeats):
            for name, factory in estimators:
                found[name].append(step_time(lambda: factory(period), calls, 1)[0])
        reference = min(found['filterpy EKF'])
        for name, _ in estimators:
            low, high = min(found[name]), max(found[name])
            print(f'| {1.0 / period:.0f} Hz | {name} | {1e6 * low:.0f} | {1e6 * high:.0f} | '
                  f'{low / reference:.2f} |')


def print_bank_against_imm(seeds=SEEDS):
    """Print the bank of change hypotheses against filterpy's IMMEstimator on the same data."""
    print("\nThe bank of change hypotheses (SlipEKF) against filterpy's IMMEstimator with a "
          'steady and a jump model (lhd_smpc.tools.benchmarks.imm), the same paper-schedule runs '
          f'(seeds {", ".join(map(str, seeds))}, 400 s):\n')
    print('| case | estimator | RMS beta t >= 5 s | RMS beta steady | steps settled in 2 s | '
          'in 3 s | mean settle [s] | worst settle [s] | 3 sigma coverage |')
    print('|---|---|---|---|---|---|---|---|---|')
    cases = (('lockstep 5 Hz', {'measurement_period': 0.2, **PAPER}),
             ('real time 50 Hz (20 % jitter)',
              {'measurement_period': 0.02, 'jitter': 0.2, **PAPER}))
    for name, case in cases:
        for label, estimator in (('bank (SlipEKF)', None),
                                 ('IMMEstimator', ImmSlipEstimator)):
            found = [metrics(circle_run(seed=seed, estimator=estimator, **case))
                     for seed in seeds]
            settle = np.concatenate([m.settle for m in found])
            print(f'| {name} | {label} | {np.mean([m.rms_beta for m in found]):.4f} | '
                  f'{np.mean([m.rms_beta_steady for m in found]):.4f} | '
                  f'{int(np.sum(settle <= 2.0))}/{settle.size} | '
                  f'{int(np.sum(settle <= 3.0))}/{settle.size} | {np.mean(settle):.2f} | '
                  f'{settle.max():.1f} | {min(m.coverage for m in found):.3f} |')
