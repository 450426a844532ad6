"""
Real-time factor of the closed loop: the core loop without ROS, and the five nodes over ROS.

Issue 7's targets: the ROS-free loop (:func:`lhd_smpc.scenario.run`) at least 300 times faster
than real time on the paper scenario (``config/paper_circle.yaml``, 400 s simulated, 2000
control steps of 0.2 s), and the lockstep loop through all five nodes at least 20 times.

- **Core loop**: :func:`lhd_smpc.scenario.run` for the runs of the report
  (:data:`lhd_smpc.tools.report.RUNS`, with their parameter overrides), ``REPEATS`` rounds over
  them in turn; the median and best real-time factor (simulated time over wall time of the
  loop), the wall time per control step, and the factor by the CPU time of the process instead
  (less sensitive to other jobs on the machine, which the load average printed first tells
  about).
- **ROS lockstep**: :class:`lhd_smpc.nodes.bringup.Loop` in a fresh ``rclpy.Context`` (as
  :func:`lhd_smpc.tools.report.run_once` does), ``ROS_DURATION`` simulated seconds per controller,
  on each executor of :data:`lhd_smpc.nodes.runner.EXECUTORS` in turn (the EventsExecutor
  and, as the reference, rclpy's SingleThreadedExecutor; the ratio of their wall times carries
  the claim); the real-time factor counts from the start of :meth:`Loop.run` (discovery
  included). One more run of the default controller per executor with a subscriber to ``odom``
  and ``cmd_articulation_rate`` gives the end-to-end latency: the cycle time (wall time
  between two commands: simulator step, publication, slip_estimator, tracking_error,
  switching_mpc and every DDS hop), and the time from the recorder's receipt of ``odom`` to
  its receipt of the command answering it (what the report's ``latency`` is).

It sets nothing about DDS: run it as ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ROS_DOMAIN_ID=<random> PYTHONPATH=. .venv/bin/python -m lhd_smpc.tools.benchmarks loop``; it
refuses to run unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is ``LOCALHOST`` or ``OFF``.
"""

import math
import os
import statistics
import time

from lhd_smpc.nodes.bringup import config_path, isolated_loop
from lhd_smpc.nodes.conversions import stamp_to_seconds
from lhd_smpc.nodes.recorder import TopicRecorder
from lhd_smpc.nodes.runner import EXECUTORS
from lhd_smpc.scenario import run, scenario_parameters
from lhd_smpc.tools.report import RUNS
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

DURATION = 400.0
ROS_DURATION = 100.0
REPEATS = 5
SCENARIO = 'paper_circle.yaml'
ISOLATED_RANGES = ('LOCALHOST', 'OFF')


def check_isolation(environ=None):
    """
    Refuse to go on unless DDS discovery is confined to this machine.

    :raises SystemExit: with the reason, when ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is not
        ``LOCALHOST`` or ``OFF``
    """
    environ = os.environ if environ is None else environ
    value = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    if value not in ISOLATED_RANGES:
        raise SystemExit(
            f'loop benchmark: refusing to run with ROS_AUTOMATIC_DISCOVERY_RANGE={value!r}: '
            'set it to LOCALHOST (or OFF) and pick a random ROS_DOMAIN_ID, e.g. '
            'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$((RANDOM % 100 + 1)) '
            'python -m lhd_smpc.tools.benchmarks loop')


def run_parameters(base, table):
    """Return the node parameters of one controller: ``base`` with its overrides on top."""
    return {node: {**values, **table.get(node, {})} for node, values in base.items()}


def core_loop(duration=DURATION, repeats=REPEATS):
    """
    Time :func:`lhd_smpc.scenario.run` for every controller of the report.

    :return: ``[(label, [(ScenarioResult, CPU seconds of the run), ...]), ...]``
    """
    config = config_path(SCENARIO)
    base = scenario_parameters(str(config.parent), str(config))
    parameters = [run_parameters(base, table) for _, _, table in RUNS]
    runs = [[] for _ in RUNS]
    # Round robin over the controllers: a slow phase of the machine falls on all of them
    # alike instead of on every repeat of one.
    for _ in range(repeats):
        for index, values in enumerate(parameters):
            start = time.process_time()
            result = run(values, duration)
            runs[index].append((result, time.process_time() - start))
    return [(label, results) for (label, _, _), results in zip(RUNS, runs)]


def ros_loop(table, duration=ROS_DURATION, record=False, executor=None):
    """
    Run the five nodes in lockstep in a context of their own for ``duration`` simulated seconds.

    :param table: parameter overrides per node (a :data:`lhd_smpc.tools.report.RUNS` entry's)
    :param record: add a subscriber to ``odom`` and ``cmd_articulation_rate`` (for the latency)
    :param executor: one of :data:`lhd_smpc.nodes.runner.EXECUTORS` (``None``: the default)
    :return: ``(simulated seconds, wall seconds, recorder or None)``
    """
    def recorder_of(context):
        if not record:
            return []
        return [TopicRecorder({'odom': Odometry, 'cmd_articulation_rate': Float64},
                              context=context,
                              parameter_overrides=[Parameter('use_sim_time', value=True)])]

    with isolated_loop(config_path(SCENARIO), table, recorder_of,
                       ros_args=['--log-level', 'warn'], executor=executor) as (loop, extras):
        start_time = loop.sim_time
        wall = loop.run(duration)
        return loop.sim_time - start_time, wall, extras[0] if extras else None


def latencies(recorder):
    """
    Return ``(cycle times, odom-to-command times)`` [s] of a recorded lockstep run.

    The cycle time is the wall time between two consecutive commands; the ``k``-th command
    answers the ``k``-th distinct ``odom`` stamp.
    """
    first_seen = {}
    for wall, msg in recorder.messages['odom']:
        first_seen.setdefault(stamp_to_seconds(msg.header.stamp), wall)
    odom = [first_seen[stamp] for stamp in sorted(first_seen)]
    commands = [wall for wall, _ in recorder.messages['cmd_articulation_rate']]
    count = min(len(odom), len(commands))
    answer = np.array(commands[:count]) - np.array(odom[:count])
    return np.diff(commands), answer


def percentile_row(values, separator=' | '):
    """Return the Markdown cells ``p50 | p99 | max`` of ``values`` [s], in milliseconds."""
    values = 1e3 * np.asarray(values)
    if values.size == 0:
        return separator.join(('n/a',) * 3)
    return separator.join((f'{np.percentile(values, 50):.2f}', f'{np.percentile(values, 99):.2f}',
                           f'{values.max():.2f}'))


def main():
    """Print the real-time factors of the core loop and of the ROS loop as Markdown tables."""
    check_isolation()
    load = ', '.join(f'{value:.2f}' for value in os.getloadavg())
    print(f'Paper scenario ({SCENARIO}), this machine ({os.cpu_count()} cores, load average '
          f'{load} at the start; one process). Targets (issue 7): core loop >= 300x real '
          'time, ROS lockstep loop >= 20x, with one measurement per control period (the 50 '
          'Hz odometry run fuses ten).\n')
    print(f'Core loop without ROS (`lhd_smpc.scenario.run`), {DURATION:.0f} s simulated '
          f'({int(round(DURATION / 0.2))} control steps), {REPEATS} runs per controller:\n')
    print('| controller | real-time factor (median) | best | wall per step [ms] (median) | '
          'by CPU time, setup included (median) |')
    print('|---|---|---|---|---|')
    for label, runs in core_loop():
        factors = [result.real_time_factor for result, _ in runs]
        walls = [result.wall_time / max(result.trace.t.size - 1, 1) for result, _ in runs]
        cpu = [(result.trace.t[-1] - result.trace.t[0]) / max(seconds, 1e-12)
               for result, seconds in runs]
        print(f'| {label} | {statistics.median(factors):.0f}x | {max(factors):.0f}x | '
              f'{1e3 * statistics.median(walls):.3f} | {statistics.median(cpu):.0f}x |',
              flush=True)
    print(f'\nROS lockstep loop (five nodes, one executor, fresh context each), '
          f'{ROS_DURATION:.0f} s simulated, each executor in turn; wall time from the start of '
          '`Loop.run` (discovery included); speed-up = single_threaded wall / events wall of '
          'the same controller:\n')
    print('| controller | executor | simulated [s] | wall [s] | real-time factor | speed-up |')
    print('|---|---|---|---|---|---|')
    for label, _, table in RUNS:
        walls = {}
        for executor in EXECUTORS:
            simulated, wall, _ = ros_loop(table, executor=executor)
            walls[executor] = wall
            print(f'| {label} | {executor} | {simulated:.1f} | {wall:.2f} | '
                  f'{simulated / wall:.1f}x | '
                  f'{_speed_up(walls) if executor == EXECUTORS[-1] else ""} |', flush=True)
    label, _, table = next(entry for entry in RUNS if not entry[2])
    print(f'\nEnd-to-end latency, {label}, same loop plus a subscriber to odom and '
          'cmd_articulation_rate, per executor:\n')
    print('| executor | quantity | samples | p50 [ms] | p99 [ms] | max [ms] |')
    print('|---|---|---|---|---|---|')
    shares = {}
    for executor in EXECUTORS:
        simulated, wall, recorder = ros_loop(table, record=True, executor=executor)
        cycles, answers = latencies(recorder)
        print(f'| {executor} ({simulated / wall:.1f}x real time) | cycle: command to command | '
              f'{cycles.size} | {percentile_row(cycles)} |')
        print(f'| {executor} | odom received to command received | {answers.size} | '
              f'{percentile_row(answers)} |', flush=True)
        budget = 0.2 / 20.0
        shares[executor] = float(np.mean(cycles <= budget)) if cycles.size else math.nan
    fits = '; '.join(f'{executor}: {100.0 * share:.1f} %' for executor, share in shares.items())
    print(f'\n{fits} of the cycles fit the 20x budget of {1e3 * 0.2 / 20.0:.0f} ms.')


def _speed_up(walls):
    """Return single_threaded wall over events wall, as text."""
    return f'{walls["single_threaded"] / walls["events"]:.2f}x'
