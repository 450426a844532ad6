"""
Closed-loop metrics for the report and the tests: errors after settling, violations, switches.

A run is a :class:`Trace`: arrays sampled once per control period. The errors in it are the
true geometric errors (from the simulator's true state, not the noisy odometry), so every
controller is judged by the same ruler.
"""

from dataclasses import dataclass, field, fields
import math

import numpy as np


@dataclass
class Trace:
    """
    One closed-loop run, one sample per control period.

    :param t: time since the start [s]
    :param x: front axle x [m]
    :param y: front axle y [m]
    :param theta: front body heading [rad]
    :param gamma: articulation angle [rad]
    :param u: commanded articulation rate [rad/s]
    :param mode: switching mode (1-based; NaN where the controller has none)
    :param alpha: true rear slip [rad]
    :param beta: true front slip [rad]
    :param alpha_hat: estimated rear slip [rad]
    :param beta_hat: estimated front slip [rad]
    :param e_d: true lateral error (left positive) [m]
    :param e_h: true heading error theta_f - theta_p [rad]
    :param e_c: true curvature error kappa_ss - kappa_p [1/m]
    :param latency: wall time from the measurement to the command [s] (NaN where unknown)
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    gamma: np.ndarray
    u: np.ndarray
    mode: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    alpha_hat: np.ndarray
    beta_hat: np.ndarray
    e_d: np.ndarray
    e_h: np.ndarray
    e_c: np.ndarray
    latency: np.ndarray = field(default_factory=lambda: np.empty(0))

    def __post_init__(self):
        for item in fields(self):
            setattr(self, item.name, np.asarray(getattr(self, item.name), dtype=float))
        size = self.t.size
        for item in fields(self):
            if item.name != 'latency' and getattr(self, item.name).size != size:
                raise ValueError(f'{item.name}: {getattr(self, item.name).size} samples, '
                                 f't has {size}')

    def as_dict(self):
        """Return the arrays as lists, for JSON."""
        return {item.name: getattr(self, item.name).tolist() for item in fields(self)}


def _rms(values):
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else math.nan


def _max_abs(values):
    return float(np.max(np.abs(values))) if values.size else math.nan


def summarize(trace, settle_time=10.0, gamma_max=0.785, error_bound=0.2, wall_time=None):
    """
    Return the report's metrics of one run as a flat dict.

    :param settle_time: errors are measured after this time [s]
    :param gamma_max: articulation bound [rad]; a sample beyond it (by 1e-9) is a violation
    :param error_bound: the paper's error bound |e| <= 0.2 [m, rad, 1/m]
    :param wall_time: wall-clock duration of the run [s], for the real-time factor
    """
    after = trace.t >= settle_time
    latency = trace.latency[np.isfinite(trace.latency)] if trace.latency.size else trace.latency
    mode = trace.mode
    metrics = {
        'duration_s': float(trace.t[-1] - trace.t[0]) if trace.t.size else 0.0,
        'rms_e_d_m': _rms(trace.e_d[after]),
        'max_e_d_m': _max_abs(trace.e_d[after]),
        'rms_e_h_rad': _rms(trace.e_h[after]),
        'max_e_h_rad': _max_abs(trace.e_h[after]),
        'rms_e_c_per_m': _rms(trace.e_c[after]),
        'max_e_c_per_m': _max_abs(trace.e_c[after]),
        'gamma_violations': int(np.count_nonzero(np.abs(trace.gamma) > gamma_max + 1e-9)),
        'error_bound_exceeded_pct': 100.0 * float(np.mean(np.abs(trace.e_d[after])
                                                          > error_bound)) if after.any()
        else math.nan,
        'non_finite_commands': int(np.count_nonzero(~np.isfinite(trace.u))),
        'mode_switches': int(np.count_nonzero(np.diff(mode[np.isfinite(mode)]) != 0)),
        'rms_beta_error_rad': _rms((trace.beta_hat - trace.beta)[trace.t >= 5.0]),
        'latency_p50_ms': 1e3 * float(np.percentile(latency, 50)) if latency.size else math.nan,
        'latency_p99_ms': 1e3 * float(np.percentile(latency, 99)) if latency.size else math.nan,
    }
    if wall_time:
        metrics['real_time_factor'] = metrics['duration_s'] / wall_time
    return metrics


COLUMNS = (
    ('rms_e_d_m', 'RMS e_d [m]', '{:.4f}'),
    ('max_e_d_m', 'max abs e_d [m]', '{:.3f}'),
    ('rms_e_h_rad', 'RMS e_h [rad]', '{:.4f}'),
    ('rms_e_c_per_m', 'RMS e_c [1/m]', '{:.4f}'),
    ('gamma_violations', 'gamma bound violations', '{:d}'),
    ('non_finite_commands', 'non-finite commands', '{:d}'),
    ('mode_switches', 'mode switches', '{:d}'),
    ('rms_beta_error_rad', 'RMS beta_hat error [rad]', '{:.4f}'),
    ('latency_p50_ms', 'latency p50 [ms]', '{:.2f}'),
    ('latency_p99_ms', 'latency p99 [ms]', '{:.2f}'),
    ('real_time_factor', 'real-time factor', '{:.1f}'),
)


def markdown_table(results, columns=COLUMNS):
    """Return a Markdown table with one row per run: ``results`` maps a label to its metrics."""
    header = '| controller | ' + ' | '.join(title for _, title, _ in columns) + ' |'
    rule = '|---' * (len(columns) + 1) + '|'
    rows = [header, rule]
    for label, metrics in results.items():
        cells = []
        for key, _, form in columns:
            value = metrics.get(key, math.nan)
            if isinstance(value, float) and not math.isfinite(value):
                cells.append('n/a')
            else:
                cells.append(form.format(value))
        rows.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(rows)


@dataclass(frozen=True)
class Evaluation:
    """
    How :func:`lhd_smpc.tools.report.trace_of` measured the true errors.

    :param route: the :class:`lhd_smpc.direction.RouteTracker` on the ground truth
    :param segment: the segment of each sample (0-based)
    :param goal_reached_at: trace time the true pose passed the end of an open route [s], or
        ``None``
    """

    route: object
    segment: np.ndarray
    goal_reached_at: object


def segment_metrics(trace, segment, ends, directions, until=None):
    """
    Return per-segment metrics of a route run: one dict per segment.

    :param trace: the run's :class:`Trace`
    :param segment: the segment tracked at each sample (0-based)
    :param ends: the travel end ``(x, y)`` of each segment (its cusp, or the route's end) [m]
    :param directions: +1 / -1 per segment
    :param until: the samples from this time on are left out (the goal reached) [s]
    :return: ``direction``, ``samples``, ``rms_e_d_m``, ``max_e_d_m`` and, for a segment that
        ends at a cusp, ``cusp_distance_m``: the front axle's distance to the cusp at the first
        sample on the next segment (the vehicle stopped there, or just past it)
    """
    segment = np.asarray(segment)
    keep = np.ones(trace.t.size, dtype=bool) if until is None else trace.t < until
    rows = []
    for index, (end, direction) in enumerate(zip(ends, directions)):
        mask = keep & (segment == index)
        row = {'direction': 'forward' if direction > 0 else 'reverse',
               'samples': int(np.count_nonzero(mask)), 'rms_e_d_m': _rms(trace.e_d[mask]),
               'max_e_d_m': _max_abs(trace.e_d[mask])}
        if index < len(ends) - 1:
            later = np.flatnonzero(segment > index)
            row['cusp_distance_m'] = (
                float(math.hypot(trace.x[later[0]] - end[0], trace.y[later[0]] - end[1]))
                if later.size else math.nan)
        rows.append(row)
    return rows
