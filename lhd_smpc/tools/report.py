"""
The main job: the paper's experiment end to end over ROS, and the report of it.

``python -m lhd_smpc.tools.report [--config FILE] [--output DIR] [--duration S] [--jobs N]`` runs
the same scenario (``config/paper_circle.yaml`` by default) with five runs, each through the
five real nodes in lockstep over DDS (in this process, or with ``--jobs N`` in N worker
processes at a time, one run each, every worker on a ROS_DOMAIN_ID of its own and in a process
group of its own that ends with the report):

- the paper's switching MPC (the ``paper`` model of eqs. 20-21 and the paper's errors),
- the non-switching MPC (the ``paper`` model, one mode tuned for zero slip),
- the slip-aware switching MPC (the package default),
- the same with odometry at 50 Hz, ten measurements per control period (``kinematic_sim``
  ``measurements_per_command``): the slip estimator fuses every one,
- pure pursuit with the articulated inverse kinematics (a geometric baseline).

A route scenario (``path.type: route``, e.g. ``config/lhd_cycle.yaml``: forward and reverse
segments, cusps) runs the slip-aware switching MPC only, and adds a table per segment: max and
RMS ``|e_d|`` while on it and the distance to its cusp when the vehicle stopped there.

It writes into the output folder the figures after the paper's Figs. 5-7 (PNG), the metrics as
``metrics.md`` and ``metrics.json``, and one rosbag2 per run in MCAP (``bags/<run>``) with every
topic, which ``ros2 bag`` and Foxglove open. The errors are measured against the simulator's
ground truth, the same ruler for every controller.
"""

import argparse
import json
import math
import os
from pathlib import Path
import pickle
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
from lhd_smpc.direction import RouteTracker
from lhd_smpc.metrics import Evaluation, markdown_table, segment_metrics, summarize, Trace
from lhd_smpc.nodes.bringup import config_path, isolated_loop
from lhd_smpc.nodes.conversions import pose_yaw, stamp_to_seconds
from lhd_smpc.nodes.recorder import TopicRecorder
from lhd_smpc.path import build_path
from lhd_smpc.settings import (load_parameters, path_spec, planner_route, projection_settings,
                               vehicle_params)
from lhd_smpc.tools.bag import write_mcap
from lhd_smpc.tools.plots import plot_errors, plot_inputs, plot_paths
from lhd_smpc.tools.processes import start_process, stop_process
from nav_msgs.msg import Odometry, Path as PathMsg
import numpy as np
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, UInt8

PAPER_ERRORS = {'tracking_error': {'definition': 'paper'},
                'switching_mpc': {'model': 'paper', 'error_definition': 'paper'}}

RECORDER_WAIT = 30.0  # [s] of wall time the last messages of a run may take to be recorded
FAST_ODOMETRY = 'slip-aware switching MPC, 50 Hz odometry'
# The run of a route scenario (path.type: route).
ROUTE_RUN = 'slip_aware_switching'
# label, file-system name, parameter overrides per node
RUNS = (
    ('paper switching MPC', 'paper_switching', PAPER_ERRORS),
    ('non-switching MPC', 'non_switching',
     {'tracking_error': {'definition': 'paper'},
      'switching_mpc': {'model': 'paper', 'error_definition': 'paper', 'switching': False,
                        'mode_alpha': [0.0, 0.03, 0.065], 'mode_beta': [0.0, 0.03, 0.065]}}),
    ('slip-aware switching MPC', 'slip_aware_switching', {}),
    (FAST_ODOMETRY, 'slip_aware_odom_50hz',
     {'kinematic_sim': {'measurements_per_command': 10}}),
    ('pure pursuit', 'pure_pursuit', {'switching_mpc': {'controller': 'pure_pursuit'}}),
)

TOPICS = {
    'reference_path': PathMsg, 'odom': Odometry, 'joint_states': JointState,
    'true_slip': Vector3Stamped, 'ground_truth/odom': Odometry,
    'ground_truth/joint_states': JointState, 'slip_estimate': TwistWithCovarianceStamped,
    'odometry/filtered': Odometry, 'odometry/gated': Odometry,
    'tracking_error': Vector3Stamped, 'tracking_reference': PathMsg,
    'cmd_articulation_rate': Float64, 'switching_mode': UInt8, 'predicted_path': PathMsg,
    '/diagnostics': DiagnosticArray, '/clock': Clock,
}
DECODED = ('odom', 'true_slip', 'ground_truth/odom', 'ground_truth/joint_states',
           'slip_estimate', 'cmd_articulation_rate', 'switching_mode')


def run_once(config, overrides, duration, progress=None):
    """
    Run one closed loop over ROS in a context of its own.

    :param overrides: ``{node_name: {parameter: value}}`` over ``config``
    :return: ``(recorder, wall_time)``; the recorder holds every message
    """
    def recorder_of(context):
        return [TopicRecorder(TOPICS, latched=('reference_path',), decode=DECODED,
                              context=context,
                              parameter_overrides=[Parameter('use_sim_time', value=True)])]

    with isolated_loop(config, overrides, recorder_of) as (loop, (recorder,)):
        wall = loop.run(duration, progress=progress)
        # Let the last state, and the command answering it, reach the recorder (bounded; on a
        # busy machine the recorder's backlog of ten states per period can take seconds).
        sim = loop.nodes['kinematic_sim'].parameters
        steps = int(round(duration / sim['control_period']))
        states = sim['measurements_per_command'] * steps + 1
        deadline = time.monotonic() + RECORDER_WAIT
        while time.monotonic() < deadline and (
                len(_stamps(recorder.messages['ground_truth/odom'], duration)) < states
                or len(recorder.messages['cmd_articulation_rate']) < steps + 1):
            loop.executor.spin_once(timeout_sec=0.05)
        return recorder, wall


def _by_stamp(messages, value):
    return {stamp_to_seconds(msg.header.stamp): value(msg) for _, msg in messages}


def _stamps(messages, duration):
    """Return the distinct stamps up to ``duration`` (the simulator repeats a waiting state)."""
    stamps = []
    for _, msg in messages:
        stamp = stamp_to_seconds(msg.header.stamp)
        if stamps and (stamp <= stamps[-1] or stamp > stamps[0] + duration + 1e-6):
            continue
        stamps.append(stamp)
    return stamps


def _control_instants(stamps, period):
    """
    Return the stamps ``t_0 + k period``: the states the MPC answered.

    :raises RuntimeError: a control instant is missing (the recording lost it), since the
        commands are matched to the instants in order
    """
    first = stamps[0] if stamps else 0.0
    instants = [stamp for stamp in stamps
                if abs(stamp - first - period * round((stamp - first) / period)) < 1e-6]
    gaps = np.flatnonzero(np.diff(instants) > 1.5 * period)
    if gaps.size:
        raise RuntimeError(f'report: no recorded state at the control instant after '
                           f'{instants[gaps[0]]:.3f} s; the commands cannot be matched')
    return instants


def trace_of(recorder, parameters, duration):
    """
    Build the :class:`Trace` of a recorded run, one sample per control instant.

    The true errors come from the ground-truth pose and slip on the scenario's path (on a route,
    on the segment the true pose and speed are on); the command, mode and estimate are matched
    to the state they answered.

    :return: ``(trace, evaluation)``, the :class:`Evaluation` of the true errors
    """
    messages = recorder.messages
    truth = messages['ground_truth/odom']
    stamps = _control_instants(_stamps(truth, duration),
                               float(parameters['kinematic_sim']['control_period']))
    count = min(len(stamps), len(messages['cmd_articulation_rate']))
    stamps = stamps[:count]
    pose = _by_stamp(truth, lambda m: (m.pose.pose.position.x, m.pose.pose.position.y,
                                       pose_yaw(m.pose.pose)))
    gamma = _by_stamp(messages['ground_truth/joint_states'], lambda m: m.position[0])
    slip = _by_stamp(messages['true_slip'], lambda m: (m.vector.y, m.vector.x))
    estimate = _by_stamp(messages['slip_estimate'],
                         lambda m: (m.twist.twist.linear.y, m.twist.twist.linear.x))
    odom_wall = {}
    for wall, msg in messages['odom']:
        odom_wall.setdefault(stamp_to_seconds(msg.header.stamp), wall)
    commands = messages['cmd_articulation_rate'][:count]
    modes = [msg.data for _, msg in messages['switching_mode']]

    speed = _by_stamp(truth, lambda m: m.twist.twist.linear.x)
    tracking, planner = parameters['tracking_error'], parameters['path_planner']
    plant, projection = vehicle_params(parameters['kinematic_sim']), projection_settings(tracking)
    if planner['path.type'] == 'route':
        planned = planner_route(planner)
        route = RouteTracker(planned.xy, planned.yaw, plant, 'paper', projection, 'false',
                             cusp_tolerance=tracking['cusp_tolerance'],
                             stop_speed=tracking['min_speed'])
    else:
        route = RouteTracker.from_path(build_path(path_spec(planner)), plant, 'paper',
                                       projection)
    rows, segments = [], []
    goal_reached_at = None
    for index, stamp in enumerate(stamps):
        x, y, theta = pose[stamp]
        alpha, beta = slip.get(stamp, (math.nan, math.nan))
        errors = route.update(x, y, theta, gamma[stamp], alpha, beta, speed[stamp])
        segments.append(route.index)
        if route.goal_reached and goal_reached_at is None:
            goal_reached_at = stamp - stamps[0]
        alpha_hat, beta_hat = estimate.get(stamp, (math.nan, math.nan))
        wall, command = commands[index]
        latency = wall - odom_wall[stamp] if stamp in odom_wall else math.nan
        # No mode for pure pursuit; a mode still in flight at the end holds the last one.
        mode = modes[min(index, len(modes) - 1)] if modes else math.nan
        rows.append((stamp, x, y, theta, gamma[stamp], command.data, mode, alpha, beta,
                     alpha_hat, beta_hat, errors.e_d, errors.e_h, errors.e_c, latency))
    columns = np.array(rows, dtype=float).T
    names = ('t', 'x', 'y', 'theta', 'gamma', 'u', 'mode', 'alpha', 'beta', 'alpha_hat',
             'beta_hat', 'e_d', 'e_h', 'e_c', 'latency')
    trace = Trace(**dict(zip(names, columns)))
    trace.t = trace.t - trace.t[0]
    return trace, Evaluation(route, np.array(segments), goal_reached_at)


def segment_table(rows):
    """Return the Markdown table of :func:`lhd_smpc.metrics.segment_metrics` rows."""
    lines = ['| segment | direction | max abs e_d [m] | RMS e_d [m] | distance to its cusp when '
             'stopped [m] |', '|---|---|---|---|---|']
    for number, row in enumerate(rows, start=1):
        cusp = row.get('cusp_distance_m')
        lines.append(f'| {number} | {row["direction"]} | {row["max_e_d_m"]:.3f} | '
                     f'{row["rms_e_d_m"]:.4f} | '
                     + ('end of the route' if cusp is None else f'{cusp:.3f}') + ' |')
    return '\n'.join(lines)


def _run_one(config, base, duration, label, name, table, output):
    """Run one controller of the report; write its bag; return ``(trace, evaluation, metrics)``."""
    print(f'[{label}] running ...', flush=True)
    parameters = {node: {**values, **table.get(node, {})} for node, values in base.items()}
    recorder, wall = run_once(config, table, duration, progress=lambda loop, lb=label: print(
        f'[{lb}]   t_sim = {loop.sim_time:5.0f} s', flush=True))
    trace, evaluation = trace_of(recorder, parameters, duration)
    gamma_max = float(parameters['kinematic_sim']['gamma_max'])
    metrics = summarize(trace, gamma_max=gamma_max, wall_time=wall)
    count = write_mcap(output / 'bags' / name, recorder.records, recorder.topic_types)
    print(f'[{label}] done in {wall:.1f} s wall ({metrics["real_time_factor"]:.0f}x real '
          f'time): RMS e_d {metrics["rms_e_d_m"]:.4f} m, max {metrics["max_e_d_m"]:.3f} m; '
          f'{count} messages in bags/{name}', flush=True)
    return trace, evaluation, metrics


def argv_of(options, config, output):
    """Return the worker's command line less its ``--runs`` (the options of this report)."""
    argv = [sys.executable, '-m', 'lhd_smpc.tools.report', '--worker', '--config', str(config),
            '--output', str(output)]
    if options.duration:
        argv += ['--duration', repr(options.duration)]
    return argv


def worker_environment(index, environ=None):
    """
    Return the environment of worker ``index``: DDS discovery off, on a domain of its own.

    A worker runs its whole loop in one process and one context (one DDS participant), so it
    needs no discovery: ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` keeps it from hearing any other
    process on the machine, whichever domain that one uses (a neighbouring domain is only a
    convention: a test worker of pytest-xdist takes the next domain too). The domains still
    follow the report's own (1 to 100, wrapping).
    """
    environ = dict(os.environ if environ is None else environ)
    base = int(environ.get('ROS_DOMAIN_ID', '0') or 0)
    environ['ROS_DOMAIN_ID'] = str((base + index) % 100 + 1)
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'OFF'
    return environ


def _run_parallel(argv, runs, output, jobs):
    """
    Run each of ``runs`` in a worker process, ``jobs`` at a time; return their results in order.

    The 50 Hz odometry run (ten times the messages, the longest) starts first, so that the
    others share the remaining workers meanwhile.

    Each worker starts in a session (process group) of its own; on any error, or Ctrl-C, every
    worker still running is ended as a group before the error goes on.

    :raises RuntimeError: a worker failed, naming its run and exit status
    """
    pending = sorted(enumerate(runs), key=lambda item: item[1][0] != FAST_ODOMETRY)
    running = {}
    try:
        while pending or running:
            while pending and len(running) < jobs:
                index, (label, name, _) = pending.pop(0)
                part = output / 'parts' / f'{name}.pickle'
                if part.exists():
                    part.unlink()
                running[name] = (label, start_process(
                    argv + ['--runs', name], env=worker_environment(index)))
            time.sleep(0.2)
            for name, (label, process) in list(running.items()):
                if process.poll() is None:
                    continue
                del running[name]
                if process.returncode != 0:
                    raise RuntimeError(f'report: the worker of {label!r} exited with status '
                                       f'{process.returncode}')
    finally:
        for _, process in running.values():
            stop_process(process)
    results = []
    for _, name, _ in runs:
        part = output / 'parts' / f'{name}.pickle'
        with open(part, 'rb') as stream:
            results.append(pickle.load(stream))
        part.unlink()
    if not any((output / 'parts').iterdir()):
        (output / 'parts').rmdir()
    return results


def verdict(results):
    """Return the plain sentences of the README: does the paper's claim reproduce, by how much."""
    paper = results['paper switching MPC']['rms_e_d_m']
    fixed = results['non-switching MPC']['rms_e_d_m']
    aware = results['slip-aware switching MPC']['rms_e_d_m']
    change = 100.0 * (fixed - paper) / fixed
    if abs(change) < 10.0:
        claim = ('No meaningful difference: the claim that switching beats non-switching does '
                 "not reproduce with the paper's own model.")
    elif change > 0:
        claim = 'The claim that switching beats non-switching reproduces.'
    else:
        claim = 'Switching is worse: the claim does not reproduce.'
    better = 'better' if change > 0 else 'worse'
    lines = [
        f'Paper model, switching vs non-switching: RMS e_d {paper:.4f} m vs {fixed:.4f} m '
        f'(switching {abs(change):.1f} % {better}). {claim}',
        f'Slip-aware switching MPC: RMS e_d {aware:.4f} m, {paper / aware:.1f}x lower than the '
        "paper's switching MPC.",
    ]
    fast = results[FAST_ODOMETRY]['rms_e_d_m']
    lines.append(f'With 50 Hz odometry (the EKF fuses ten measurements per control period): '
                 f'RMS e_d {fast:.4f} m, {paper / fast:.1f}x lower than the '
                 "paper's switching MPC.")
    return lines


def main(argv=None):
    """Run the five runs on one scenario and write the report."""
    parser = argparse.ArgumentParser(prog='python -m lhd_smpc.tools.report', description=__doc__)
    parser.add_argument('--config', default=None, help='scenario parameter file '
                        '(default: config/paper_circle.yaml)')
    parser.add_argument('--output', default='output/paper_circle', help='output folder')
    parser.add_argument('--duration', type=float, default=None,
                        help="simulated seconds (default: the scenario's bringup.duration)")
    parser.add_argument('--runs', nargs='*', default=None,
                        help='subset of runs by name: ' + ', '.join(r[1] for r in RUNS))
    parser.add_argument('--jobs', type=int, default=1,
                        help='runs at a time, each in a worker process (default 1: all in '
                        'this process, one after the other)')
    parser.add_argument('--worker', action='store_true', help=argparse.SUPPRESS)
    options = parser.parse_args(argv)
    if options.jobs < 1:
        parser.error(f'--jobs: expected at least 1, got {options.jobs}')
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') not in ('LOCALHOST', 'OFF'):
        sys.exit('report: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (or OFF) and a random '
                 'ROS_DOMAIN_ID first: DDS discovery must stay on this machine (make demo does)')
    config = Path(options.config) if options.config else config_path('paper_circle.yaml')
    output = Path(options.output)
    (output / 'bags').mkdir(parents=True, exist_ok=True)
    defaults = [config_path(f'{name}.yaml') for name in
                ('path_planner', 'kinematic_sim', 'slip_estimator', 'tracking_error',
                 'switching_mpc')]
    base = load_parameters(*defaults, config, nodes=('bringup',))
    duration = options.duration or float(base['bringup'].get('duration', 400.0))
    is_route = base['path_planner'].get('path.type') == 'route'
    chosen = options.runs if options.runs is not None else (
        [ROUTE_RUN] if is_route else None)
    runs = [run for run in RUNS if chosen is None or run[1] in chosen]

    if options.worker:
        (output / 'parts').mkdir(exist_ok=True)
        for label, name, table in runs:
            result = _run_one(config, base, duration, label, name, table, output)
            with open(output / 'parts' / f'{name}.pickle', 'wb') as stream:
                pickle.dump(result, stream)
        return
    print(f'report: {config.name}, {duration:.0f} s simulated, {len(runs)} controllers, '
          f'output in {output}/' + (f', {options.jobs} at a time' if options.jobs > 1 else ''),
          flush=True)
    if options.jobs > 1:
        finished = _run_parallel(argv_of(options, config, output), runs, output, options.jobs)
    else:
        finished = [_run_one(config, base, duration, label, name, table, output)
                    for label, name, table in runs]
    traces, results, segment_rows = {}, {}, {}
    evaluation = None
    for (label, _, _), (trace, evaluation, metrics) in zip(runs, finished):
        traces[label], results[label] = trace, metrics
        if is_route:
            route = evaluation.route
            segment_rows[label] = segment_metrics(
                trace, evaluation.segment, route.segment_ends(), route.directions,
                evaluation.goal_reached_at)

    route = evaluation.route  # the segments' paths run along the heading: in travel order
    path_xy = np.vstack([path.sample(0.1)[0][::direction]
                         for path, direction in zip(route.paths, route.directions)])
    title = f'{config.stem}: {duration:.0f} s'
    plot_paths(path_xy, traces, output / 'path.png', title)
    plot_errors(traces, output / 'errors.png', title)
    plot_inputs(traces, output / 'inputs.png', title)
    table = markdown_table(results)
    lines = verdict(results) if len(results) == len(RUNS) else []
    for label, rows in segment_rows.items():
        table += f'\n\nPer segment ({label}), until the goal is reached:\n\n' + \
            segment_table(rows)
    (output / 'metrics.md').write_text(
        f'# {title}\n\nErrors after the first 10 s, against the ground truth.\n\n{table}\n\n'
        + '\n'.join(f'- {line}' for line in lines) + '\n')
    (output / 'metrics.json').write_text(json.dumps(
        {'scenario': str(config), 'duration_s': duration, 'results': results,
         'segments': segment_rows, 'verdict': lines}, indent=2))
    print('\n' + table + '\n')
    for line in lines:
        print(line)
    print(f'\nreport: figures, metrics.md, metrics.json and bags/ in {output}/')


if __name__ == '__main__':
    main()
