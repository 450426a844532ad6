"""
Soak: hours of simulated driving through the five real nodes in lockstep, watched for failure.

``python -m lhd_smpc.tools.soak [--hours 1.0] [--config FILE] [--progress S]`` runs the loop of
``config/paper_circle.yaml`` (:class:`lhd_smpc.nodes.bringup.Loop`, one process, real DDS
topics) with the paper's slip schedule (eight steps of 50 s) repeated up to the end, so the slip
keeps switching for the whole run. Beside the loop a :class:`LoopMonitor` measures, against the
simulator's ground truth, the lateral error ``|e_d|`` on the path, checks every command (finite,
within the rate bound) and articulation (within its bounds) and records every node's diagnostic
level. It prints progress with the resident memory (RSS), and a final ``PASS`` or ``FAIL`` line;
the exit code is 1 on ``FAIL``.

PASS: the loop keeps running (no stall longer than ``stall_timeout`` wall seconds), no node
reports ERROR, every command and articulation is finite and within its bounds, ``max |e_d|``
stays within the MPC's displacement bound (``error_bounds[0]``) throughout, and the RSS grows by
less than ``max_growth_mb`` from the end of the warm-up to the end.
"""

import argparse
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import sys
import time
from typing import List

from diagnostic_msgs.msg import DiagnosticArray
from lhd_smpc.nodes.bringup import config_path, Loop
from lhd_smpc.nodes.conversions import stamp_to_seconds
from lhd_smpc.nodes.qos import LATEST_QOS, sensor_qos
from lhd_smpc.path import ProjectionSettings
from nav_msgs.msg import Odometry
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

# The paper's "harsh switching" slip (Fig. 7): beta = alpha, a new value every 50 s.
PAPER_SLIP = (0.01, 0.03, 0.07, 0.03, 0.01, 0.07, 0.01, 0.03)
SLIP_PERIOD = 50.0
LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def rss_mb():
    """Return the resident set size of this process [MB] (``/proc/self/status``)."""
    try:
        with open('/proc/self/status', encoding='ascii') as status:
            for line in status:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource  # not Linux: the peak RSS is the best there is
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def slip_schedule(duration, pattern=PAPER_SLIP, period=SLIP_PERIOD):
    """
    Return ``(times, beta)`` of a piecewise-constant slip repeating ``pattern`` to ``duration``.

    :param duration: end of the schedule [s]; the last piece starts before it
    :param period: length of each piece [s]
    """
    count = max(1, int(math.ceil(duration / period - 1e-9)))
    times = [float(period * k) for k in range(count)]
    beta = [float(pattern[k % len(pattern)]) for k in range(count)]
    return times, beta


def soak_overrides(duration):
    """Return the ``Loop`` overrides of a soak: the paper's slip repeated up to ``duration``."""
    times, beta = slip_schedule(duration)
    return {'kinematic_sim': [Parameter('slip.type', value='piecewise_time'),
                              Parameter('slip.times', value=times),
                              Parameter('slip.beta', value=beta),
                              Parameter('slip.alpha_equal', value=True)]}


class LoopMonitor(Node):
    """
    Watch a running loop: the true lateral error, the commands, the articulation, diagnostics.

    :param path: the reference path (:class:`lhd_smpc.path.ReferencePath`); may be set later
        through :meth:`set_path`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams` with the bounds to check
    :param history: keep every sample in :attr:`samples` (``[t, e_d, gamma]``), every
        command in :attr:`commands` (``(wall time, u)``) and every status in :attr:`statuses`
        (``(node, level, message, {key: value})``); off for a soak, whose memory is measured
    """

    def __init__(self, path=None, params=None, history=False, **kwargs):
        super().__init__('loop_monitor', **kwargs)
        self.params = params
        self.history = history
        self.samples = []
        self.commands = []
        self.statuses = []
        self.diagnostics = {}         # node name -> (level, message) of the last status
        self.worst = {}               # node name -> worst level seen
        self.errors = []              # (wall time, node, message) of ERROR statuses (first 20)
        self.violations = []          # bound violations (first 20)
        self.states = 0
        self.command_count = 0
        self.max_abs_e_d = 0.0
        self.max_abs_gamma = 0.0
        self.max_abs_command = 0.0
        self.last_stamp = -math.inf
        self.last_state_wall = None
        self.max_gap = 0.0            # longest wall time between two new states [s]
        self.lost = 0
        self._gamma = {}
        self._settings = ProjectionSettings()
        self.path = None
        self._progress = None
        if path is not None:
            self.set_path(path)
        qos = sensor_qos('reliable')
        self.create_subscription(Odometry, 'ground_truth/odom', self._on_odom, qos)
        self.create_subscription(JointState, 'ground_truth/joint_states', self._on_joints, qos)
        self.create_subscription(Float64, 'cmd_articulation_rate', self._on_command, LATEST_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)

    def set_path(self, path):
        """Measure against ``path`` from now on (the progress starts over)."""
        self.path = path
        self._progress = None

    def reset_extremes(self):
        """Start the maxima over (after a warm-up or a deliberate fault)."""
        self.max_abs_e_d = 0.0
        self.max_gap = 0.0

    def _violation(self, text):
        if len(self.violations) < 20:
            self.violations.append(text)

    def _on_joints(self, msg):
        if not msg.position:
            return
        gamma = msg.position[0]
        stamp = stamp_to_seconds(msg.header.stamp)
        self._gamma = {stamp: gamma}
        if self.samples and self.samples[-1][0] == stamp:
            self.samples[-1][2] = gamma
        params = self.params
        if not math.isfinite(gamma):
            self._violation(f't = {stamp:.1f} s: articulation {gamma!r}')
            return
        self.max_abs_gamma = max(self.max_abs_gamma, abs(gamma))
        if params is not None and not \
                params.gamma_min - 1e-9 <= gamma <= params.gamma_max + 1e-9:
            self._violation(f't = {stamp:.1f} s: articulation {gamma:.4f} rad outside '
                            f'[{params.gamma_min}, {params.gamma_max}]')

    def _on_odom(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        if stamp <= self.last_stamp:
            return  # the simulator re-published a state nobody answered
        wall = time.monotonic()
        if self.last_state_wall is not None:
            self.max_gap = max(self.max_gap, wall - self.last_state_wall)
        self.last_state_wall = wall
        self.last_stamp = stamp
        self.states += 1
        if self.path is None:
            return
        position = msg.pose.pose.position
        projection = self.path.project((position.x, position.y), self._progress, self._settings)
        self._progress = projection.s
        self.lost += int(projection.lost)
        e_d = projection.lateral
        self.max_abs_e_d = max(self.max_abs_e_d, abs(e_d))
        if self.history:
            self.samples.append([stamp, e_d, self._gamma.get(stamp, math.nan)])

    def _on_command(self, msg):
        u = msg.data
        self.command_count += 1
        if self.history:
            self.commands.append((time.monotonic(), u))
        if not math.isfinite(u):
            self._violation(f'command {u!r}')
            return
        self.max_abs_command = max(self.max_abs_command, abs(u))
        if self.params is not None and abs(u) > self.params.gamma_rate_max + 1e-9:
            self._violation(f'command {u:.4f} rad/s beyond the rate bound '
                            f'{self.params.gamma_rate_max}')

    def _on_diagnostics(self, msg):
        for status in msg.status:
            level = int.from_bytes(status.level, 'little') if isinstance(status.level, bytes) \
                else int(status.level)
            self.diagnostics[status.name] = (level, status.message)
            if self.history:
                self.statuses.append((status.name, level, status.message,
                                      {item.key: item.value for item in status.values}))
            self.worst[status.name] = max(self.worst.get(status.name, 0), level)
            if level >= 2 and len(self.errors) < 20:
                self.errors.append((time.monotonic(), status.name, status.message))


@dataclass
class SoakResult:
    """The outcome of :func:`run_soak`; ``passed`` when ``failures`` is empty."""

    duration: float
    sim_time: float
    wall_time: float
    states: int
    commands: int
    max_abs_e_d: float
    bound: float
    max_abs_gamma: float
    max_abs_command: float
    rss_start_mb: float
    rss_warm_mb: float
    rss_end_mb: float
    max_gap_s: float
    resent: int
    worst_levels: dict
    failures: List[str] = field(default_factory=list)

    @property
    def rss_growth_mb(self):
        """Return the RSS growth from the end of the warm-up to the end [MB]."""
        return self.rss_end_mb - self.rss_warm_mb

    @property
    def passed(self):
        """Return whether the soak passed."""
        return not self.failures

    def summary(self):
        """Return the figures as one line of text."""
        return (f't_sim {self.sim_time:.0f} s in {self.wall_time:.0f} s wall '
                f'({self.sim_time / max(self.wall_time, 1e-9):.1f}x), {self.states} states, '
                f'max |e_d| {self.max_abs_e_d:.4f} m (bound {self.bound:.3f} m), max |gamma| '
                f'{self.max_abs_gamma:.3f} rad, max |u| {self.max_abs_command:.3f} rad/s, RSS '
                f'{self.rss_warm_mb:.1f} -> {self.rss_end_mb:.1f} MB '
                f'({self.rss_growth_mb:+.1f} MB), longest gap {self.max_gap_s:.2f} s, '
                f'{self.resent} commands sent again')


def run_soak(hours=1.0, config=None, progress_period=300.0, warmup=60.0, max_growth_mb=20.0,
             stall_timeout=30.0, report=print):
    """
    Run the soak and return a :class:`SoakResult`.

    :param hours: simulated time [h]
    :param config: scenario parameter file (default ``config/paper_circle.yaml``)
    :param progress_period: report every this much simulated time [s]
    :param warmup: simulated time [s] before the memory baseline (capped at 10 % of the run)
    :param max_growth_mb: largest RSS growth that passes [MB]
    :param stall_timeout: wall time [s] one progress period may take at most per 100 simulated
        seconds before the loop counts as stalled
    :param report: ``report(text)`` for the progress lines
    """
    duration = hours * 3600.0
    if not duration > 0.0:
        raise ValueError(f'hours: must be > 0, got {hours!r}')
    config = Path(config) if config else config_path('paper_circle.yaml')
    warmup = min(warmup, 0.1 * duration)
    rss_start = rss_mb()
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(config)], context=context)
    monitor = loop = None
    failures = []
    start = time.perf_counter()
    rss_warm = rss_start
    try:
        monitor = LoopMonitor(context=context)
        loop = Loop(context, soak_overrides(duration), extra_nodes=(monitor,))
        monitor.params = loop.nodes['kinematic_sim'].sim.params
        monitor.set_path(loop.nodes['path_planner'].path)
        bound = float(loop.nodes['switching_mpc'].get_parameter('error_bounds').value[0])
        checkpoints = [warmup] + [t for t in _arange(progress_period, duration, progress_period)
                                  if t > warmup] + [duration]
        report(f'soak: {duration:.0f} s simulated ({hours:g} h) of {config.name}, slip steps '
               f'every {SLIP_PERIOD:.0f} s, bound |e_d| <= {bound} m, RSS {rss_start:.1f} MB')
        last = 0.0
        for checkpoint in sorted(set(checkpoints)):
            limit = stall_timeout * max(1.0, (checkpoint - last) / 100.0)
            try:
                loop.run(duration=checkpoint, laps=0.0, wall_timeout=limit)
            except TimeoutError:
                failures.append(f'stalled: t_sim {loop.sim_time:.1f} s did not reach '
                                f'{checkpoint:.1f} s within {limit:.0f} s wall')
                break
            last = checkpoint
            if checkpoint == warmup:
                rss_warm = rss_mb()
            wall = time.perf_counter() - start
            report(f'  t_sim {loop.sim_time:7.0f} s  wall {wall:6.1f} s  '
                   f'({loop.sim_time / max(wall, 1e-9):4.1f}x)  RSS {rss_mb():6.1f} MB  '
                   f'max |e_d| {monitor.max_abs_e_d:.4f} m  levels ' + ', '.join(
                       f'{name} {LEVEL_NAMES.get(level, level)}'
                       for name, (level, _) in sorted(monitor.diagnostics.items())))
            if monitor.violations or monitor.max_abs_e_d > bound:
                break
        # Let the answer to the last state arrive, then check.
        answered, deadline = monitor.states, time.monotonic() + 1.0
        while time.monotonic() < deadline and monitor.command_count < answered:
            loop.executor.spin_once(timeout_sec=0.05)
        rss_end = rss_mb()
        result = SoakResult(
            duration=duration, sim_time=loop.sim_time, wall_time=time.perf_counter() - start,
            states=monitor.states, commands=monitor.command_count,
            max_abs_e_d=monitor.max_abs_e_d, bound=bound, max_abs_gamma=monitor.max_abs_gamma,
            max_abs_command=monitor.max_abs_command, rss_start_mb=rss_start,
            rss_warm_mb=rss_warm, rss_end_mb=rss_end, max_gap_s=monitor.max_gap,
            resent=loop.nodes['switching_mpc'].resent,
            worst_levels={name: LEVEL_NAMES.get(level, level)
                          for name, level in sorted(monitor.worst.items())},
            failures=failures)
        failures += [f'violation: {text}' for text in monitor.violations]
        failures += [f'ERROR from {name}: {message}' for _, name, message in monitor.errors]
        if monitor.max_abs_e_d > bound:
            failures.append(f'max |e_d| {monitor.max_abs_e_d:.4f} m beyond the bound {bound} m')
        if monitor.lost:
            failures.append(f'{monitor.lost} states farther than lost_distance from the path')
        if result.rss_growth_mb >= max_growth_mb:
            failures.append(f'RSS grew by {result.rss_growth_mb:.1f} MB (limit '
                            f'{max_growth_mb} MB)')
        if loop.sim_time < duration - 1e-6 and not any('stalled' in f for f in failures):
            failures.append(f'stopped at t_sim {loop.sim_time:.1f} s before {duration:.1f} s')
        if monitor.command_count < monitor.states - 1:
            failures.append(f'{monitor.states} states but only {monitor.command_count} '
                            'commands')
        return result
    finally:
        if loop is not None:
            loop.destroy()
        if monitor is not None:
            monitor.destroy_node()
        rclpy.try_shutdown(context=context)


def _arange(step, stop, spacing):
    values = []
    value = step
    while value < stop - 1e-9:
        values.append(value)
        value += spacing
    return values


def main(argv=None):
    """Run the soak from the command line; exit code 1 on FAIL."""
    parser = argparse.ArgumentParser(prog='python -m lhd_smpc.tools.soak',
                                     description=__doc__.split('\n\n')[1])
    parser.add_argument('--hours', type=float, default=1.0, help='simulated hours (1.0)')
    parser.add_argument('--config', default=None,
                        help='scenario parameter file (default: config/paper_circle.yaml)')
    parser.add_argument('--progress', type=float, default=300.0,
                        help='progress line every this many simulated seconds (300)')
    parser.add_argument('--max-growth', type=float, default=20.0,
                        help='largest RSS growth that passes [MB] (20)')
    options = parser.parse_args(argv)
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') not in ('LOCALHOST', 'OFF'):
        sys.exit('soak: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (or OFF) and a random '
                 'ROS_DOMAIN_ID first: DDS discovery must stay on this machine')
    if options.hours <= 0.0 or not math.isfinite(options.hours):
        sys.exit(f'soak: --hours must be a positive number, got {options.hours}')
    result = run_soak(options.hours, options.config, options.progress,
                      max_growth_mb=options.max_growth,
                      report=lambda text: print(text, flush=True))
    print(result.summary())
    levels = result.worst_levels.items()
    print('worst levels: ' + ', '.join(f'{name} {level}' for name, level in levels))
    for failure in result.failures:
        print(f'  failure: {failure}')
    print('PASS' if result.passed else 'FAIL', flush=True)
    return 0 if result.passed else 1


if __name__ == '__main__':
    sys.exit(main())
