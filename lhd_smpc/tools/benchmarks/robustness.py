"""
Robustness on the honest plant: actuator lag and dead time, localisation latency, a glitch.

Issue 16's benchmark, on the ROS-free loop (:func:`lhd_smpc.scenario.run`): the paper circle
(``config/paper_circle.yaml``) and the figure eight (``config/figure_eight.yaml``) at 2 m/s,
0.02 m localisation noise, odometry at 20 Hz (``measurements_per_command`` 4) and the slip
steps of each scenario compressed into the run (its values, equally spaced in time). The plant
cases:

- the actuator grid: lag ``tau`` in {0, 0.1, 0.2, 0.3, 0.5} s by dead time in {0, 0.1, 0.2} s;
- localisation latency 0.05 and 0.15 s (true stamps), on the ideal actuator and on the
  hydraulic one (tau 0.3 s, 0.1 s dead time);
- a glitch: the published position jumps 0.5 m for 1 s, on the same two actuators.

Each case runs with the controller told the true actuator, told nothing (no actuator parameter:
the node defaults, which identify the actuator online, ``actuator_identification``), told a
lag 50 % too long and 50 % too short (the true dead time), and told nothing with the
identification off (``nothing, fixed``: the paper's ideal actuator, the margin of the default
weights alone), for the paper MPC (eqs.
20-22 on the paper's error definition), the slip-aware MPC (the default) and pure pursuit. A
row prints per controller the RMS and the largest ``|e_d|`` after ``SETTLE`` seconds [m], the
RMS change of the command per period [rad/s] and the bound violations (samples with the
articulation beyond its bound / with ``|e_d|`` beyond the 0.2 m error bound). The targets of
the issue follow, each with what it measured, then the paper scenario (400 s, ideal plant) for
the "no worse than today" target.

The pose is the scenario's (``pose_source: gated`` in both files, as :func:`lhd_smpc.scenario.run`
reads it): the fix where the slip EKF's gate took it, its prediction where not. The glitch
starts at 20 s, on a slip step: through the glitch the prediction runs on the slip from before
the step.

``python -m lhd_smpc.tools.benchmarks robustness [--quick] [--jobs N] [--r-weight R]``: ``--quick``
runs 30 s instead of 40 s and only the paper circle; the runs go to ``--jobs`` processes
(default: the CPU count, at most 2); ``--r-weight`` detunes the MPCs (the default weights'
margin against a larger R).
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import copy
import functools
import math
import os
import time

from lhd_smpc.metrics import summarize
from lhd_smpc.nodes.bringup import config_path
from lhd_smpc.scenario import run, scenario_parameters
import numpy as np

DURATION, QUICK_DURATION = 40.0, 30.0
SLIP_STEP = 10.0             # [s] between two slip steps
SETTLE = 8.0                 # [s] before the errors count
NOISE = 0.02                 # [m]
ODOMETRY_PIECES = 4          # measurements per control period: 20 Hz odometry
TAUS = (0.0, 0.1, 0.2, 0.3, 0.5)
DELAYS = (0.0, 0.1, 0.2)
LATENCIES = (0.05, 0.15)
HYDRAULIC = (0.3, 0.1)       # tau, dead time of the latency and glitch cases [s]
GLITCH = {'localization.glitch_offset': [0.0, 0.5], 'localization.glitch_start': 20.0,
          'localization.glitch_duration': 1.0}
PATHS = (('paper circle', 'paper_circle.yaml'), ('figure eight', 'figure_eight.yaml'))
CONTROLLERS = (
    ('paper MPC', {'tracking_error': {'definition': 'paper'},
                   'switching_mpc': {'model': 'paper', 'error_definition': 'paper'}}),
    ('slip-aware MPC', {}),
    ('pure pursuit', {'switching_mpc': {'controller': 'pure_pursuit'}}),
)
KNOWLEDGE = ('told', 'nothing', 'tau +50%', 'tau -50%', 'nothing, fixed')
# Targets (issue 16) [m].
TOLD_RMS, TOLD_MAX, OFF_RMS, STABLE_MAX, GLITCH_ADDED, IDEAL_RMS = (
    0.03, 0.12, 0.05, 0.2, 0.04, 0.013)


def plant_cases():
    """Return ``[(label, tau, delay, {kinematic_sim overrides})]`` of the benchmark."""
    cases = [(f'tau {tau:g} d {delay:g}', tau, delay, {}) for tau in TAUS for delay in DELAYS]
    for tau, delay in ((0.0, 0.0), HYDRAULIC):
        for latency in LATENCIES:
            cases.append((f'tau {tau:g} d {delay:g} latency {latency:g}', tau, delay,
                          {'localization.latency': latency}))
        cases.append((f'tau {tau:g} d {delay:g} glitch 0.5 m 1 s', tau, delay, dict(GLITCH)))
    return cases


def told(knowledge, tau, delay):
    """
    Return the switching_mpc actuator parameters of one kind of knowledge.

    ``nothing`` sets none (the node defaults); every other kind turns the identification off,
    so that the column measures what the controller was told.
    """
    if knowledge == 'nothing':
        return {}
    if knowledge == 'nothing, fixed':
        return {'actuator_time_constant': 0.0, 'actuator_delay': 0.0,
                'actuator_identification': False}
    scale = {'tau +50%': 1.5, 'tau -50%': 0.5}.get(knowledge, 1.0)
    return {'actuator_time_constant': scale * tau, 'actuator_delay': delay,
            'actuator_identification': False}


def knowledge_of(tau, delay):
    """Return the kinds of knowledge that differ on a plant (the ideal one: told, nothing)."""
    if tau == 0.0 and delay == 0.0:
        return ('told', 'nothing')
    if tau == 0.0:
        return ('told', 'nothing', 'nothing, fixed')
    return KNOWLEDGE


@functools.lru_cache(maxsize=None)
def _scenario(path_file):
    config = config_path(path_file)
    return scenario_parameters(str(config.parent), str(config))


def parameters(path_file, duration, tau, delay, plant, knowledge, controller):
    """Return the node parameters of one run."""
    values = copy.deepcopy(_scenario(path_file))
    sim = values['kinematic_sim']
    # The scenario's slip values, a step every SLIP_STEP seconds.
    sim['slip.times'] = [SLIP_STEP * k for k in range(len(sim['slip.beta']))]
    sim['noise.position_std'] = NOISE
    values['slip_estimator']['position_std'] = NOISE
    sim['measurements_per_command'] = ODOMETRY_PIECES
    sim['actuator_time_constant'], sim['actuator_delay'] = tau, delay
    sim.update(plant)
    values['switching_mpc'].update(told(knowledge, tau, delay))
    for node, overrides in dict(CONTROLLERS)[controller].items():
        values[node].update(overrides)
    return values


def measure(job):
    """
    Run one job ``(path label, file, duration, case, knowledge, controller, mpc overrides)``.

    :return: ``((path, case label, knowledge, controller), metrics)``
    """
    path, path_file, duration, (label, tau, delay, plant), knowledge, controller, tune = job
    values = parameters(path_file, duration, tau, delay, plant, knowledge, controller)
    values['switching_mpc'].update(tune)
    trace = run(values, duration=duration).trace
    metrics = summarize(trace, settle_time=SETTLE)
    after = trace.t >= SETTLE
    metrics['rms_du'] = float(np.sqrt(np.mean(np.square(np.diff(trace.u[after])))))
    metrics['e_d_violations'] = int(np.count_nonzero(np.abs(trace.e_d[after]) > 0.2))
    return (path, label, knowledge, controller), metrics


def jobs(paths, duration, tune=None):
    """Return every job of the benchmark, in the order the tables print them."""
    result = []
    for path, path_file in paths:
        for case in plant_cases():
            for knowledge in knowledge_of(case[1], case[2]):
                for controller, _ in CONTROLLERS:
                    result.append((path, path_file, duration, case, knowledge, controller,
                                   dict(tune or {})))
    return result


def _cell(metrics):
    if metrics is None:
        return '-'
    rms, peak = metrics['rms_e_d_m'], metrics['max_e_d_m']
    if not (math.isfinite(rms) and math.isfinite(peak)):
        return 'n/a'
    return (f'{rms:.4f} / {peak:.3f} / {metrics["rms_du"]:.3f} / '
            f'{metrics["gamma_violations"]}/{metrics["e_d_violations"]}')


def print_tables(results, paths):
    """Print one Markdown table per path: a row per plant case and knowledge."""
    names = [name for name, _ in CONTROLLERS]
    for path, _ in paths:
        print(f'### {path}\n')
        print('Per controller: RMS e_d [m] / max |e_d| [m] / RMS du [rad/s] / violations '
              '(articulation / |e_d| > 0.2 m samples).\n')
        print('| plant | controller told | ' + ' | '.join(names) + ' |')
        print('|---|---|' + '---|' * len(names))
        for label, tau, delay, _ in plant_cases():
            for knowledge in knowledge_of(tau, delay):
                cells = [_cell(results.get((path, label, knowledge, name))) for name in names]
                print(f'| {label} | {knowledge} | ' + ' | '.join(cells) + ' |')
        print()


def _in_told_domain(label, tau, delay):
    return tau <= 0.3 and delay <= 0.1 and 'glitch' not in label


def _worst(results, keys, metric):
    values = [results[key][metric] for key in keys if key in results]
    return (max(values) if values else math.nan), len(values)


def targets(results, paths, controller='slip-aware MPC'):
    """Return ``[(target, measured, holds)]`` of the issue's targets for ``controller``."""
    rows = []
    cases = plant_cases()
    told_keys = [(path, label, 'told', controller) for path, _ in paths
                 for label, tau, delay, _ in cases if _in_told_domain(label, tau, delay)]
    rms, count = _worst(results, told_keys, 'rms_e_d_m')
    peak, _ = _worst(results, told_keys, 'max_e_d_m')
    violations = sum(results[key]['gamma_violations'] + results[key]['e_d_violations']
                     for key in told_keys if key in results)
    rows.append((f'tau <= 0.3 s, d <= 0.1 s, latency <= 0.15 s, told ({count} runs): worst '
                 f'RMS e_d <= {TOLD_RMS} m', f'{rms:.4f} m', rms <= TOLD_RMS))
    rows.append((f'the same: worst max |e_d| <= {TOLD_MAX} m', f'{peak:.3f} m',
                 peak <= TOLD_MAX))
    rows.append(('the same: no bound violation', f'{violations} samples', violations == 0))
    every = [(path, label, 'nothing', controller) for path, _ in paths
             for label, _, _, _ in cases]
    peak, count = _worst(results, every, 'max_e_d_m')
    rms, _ = _worst(results, every, 'rms_e_d_m')
    violations = sum(results[key]['gamma_violations'] + results[key]['e_d_violations']
                     for key in every if key in results)
    rows.append((f'told nothing (the defaults), every case ({count} runs): stable (max |e_d| '
                 f'within the {STABLE_MAX} m error bound, no bound violation)',
                 f'max {peak:.3f} m, worst RMS {rms:.4f} m, {violations} samples',
                 peak <= STABLE_MAX and violations == 0))
    for kinds, name in ((('tau +50%', 'tau -50%'), 'tau 50 % off'),
                        (('nothing',), 'identified online (told nothing)')):
        keys = [(path, label, kind, controller) for path, _ in paths
                for label, tau, delay, _ in cases if _in_told_domain(label, tau, delay)
                for kind in kinds]
        rms, count = _worst(results, keys, 'rms_e_d_m')
        peak, _ = _worst(results, keys, 'max_e_d_m')
        rows.append((f'{name} ({count} runs): stable, worst RMS e_d <= {OFF_RMS} m',
                     f'{rms:.4f} m (max |e_d| {peak:.3f} m)',
                     rms <= OFF_RMS and peak <= STABLE_MAX))
    keys = [(path, 'tau 0.5 d 0.2', 'told', controller) for path, _ in paths]
    peak, _ = _worst(results, keys, 'max_e_d_m')
    rms, _ = _worst(results, keys, 'rms_e_d_m')
    rows.append((f'tau 0.5 s + d 0.2 s, told: stable (max |e_d| within the {STABLE_MAX} m '
                 'error bound)', f'max {peak:.3f} m, RMS {rms:.4f} m', peak <= STABLE_MAX))
    for tau, delay in ((0.0, 0.0), HYDRAULIC):
        base = f'tau {tau:g} d {delay:g}'
        added = []
        for path, _ in paths:
            clean = results.get((path, base, 'told', controller))
            glitch = results.get((path, f'{base} glitch 0.5 m 1 s', 'told', controller))
            if clean and glitch:
                added.append(glitch['max_e_d_m'] - clean['max_e_d_m'])
        worst = max(added) if added else math.nan
        rows.append((f'{base}: a 0.5 m, 1 s glitch adds <= {GLITCH_ADDED} m to max |e_d| '
                     '(gated pose; the glitch hides a slip step)',
                     f'{worst:+.3f} m', worst <= GLITCH_ADDED))
    return rows


def ideal_report_row():
    """Return the slip-aware RMS e_d of the paper scenario (400 s, ideal plant) [m]."""
    config = config_path('paper_circle.yaml')
    values = scenario_parameters(str(config.parent), str(config))
    return summarize(run(values, duration=400.0).trace)['rms_e_d_m']


def main(argv=None):
    """Run the benchmark and print its tables and targets."""
    parser = argparse.ArgumentParser(prog='python -m lhd_smpc.tools.benchmarks robustness')
    parser.add_argument('--quick', action='store_true', help='30 s runs, paper circle only')
    parser.add_argument('--jobs', type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument('--r-weight', type=float, default=None,
                        help='input-rate weight R of the MPCs instead of the default (detuning)')
    options = parser.parse_args(argv or [])
    duration = QUICK_DURATION if options.quick else DURATION
    paths = PATHS[:1] if options.quick else PATHS
    tune = {} if options.r_weight is None else {'r_weight': options.r_weight}
    work = jobs(paths, duration, tune)
    start = time.perf_counter()
    print(f'{len(work)} runs of {duration:.0f} s on {options.jobs} processes; load average '
          f'{os.getloadavg()[0]:.1f}' + (f'; r_weight {options.r_weight:g}' if tune else '')
          + '\n')
    if options.jobs > 1:
        with ProcessPoolExecutor(max_workers=options.jobs) as pool:
            results = dict(pool.map(measure, work, chunksize=4))
    else:
        results = dict(map(measure, work))
    print_tables(results, paths)
    print('### Targets (slip-aware MPC)\n')
    print('| target | measured | holds |')
    print('|---|---|---|')
    for target, measured, holds in targets(results, paths):
        print(f'| {target} | {measured} | {"yes" if holds else "NO"} |')
    ideal = ideal_report_row()
    print(f'| ideal plant no worse than today: paper scenario (400 s) slip-aware RMS e_d <= '
          f'{IDEAL_RMS} m | {ideal:.4f} m | {"yes" if ideal <= IDEAL_RMS else "NO"} |')
    print(f'\nWall time {time.perf_counter() - start:.0f} s.')
