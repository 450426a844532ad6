"""
bringup: the five nodes of the loop in one process on one executor.

``bringup [--realtime] [--duration S] [--laps N] [--ros-args --params-file FILE ...]``

Without a ``--params-file`` it loads the installed ``config/paper_circle.yaml`` (the paper's
scenario). Lockstep by default: the simulator advances one control period per command, so the
run is deterministic and as fast as the controller answers; ``--realtime`` adds
``config/realtime.yaml`` (the simulator on a timer, the MPC on its own timer). The scenario ends
after ``duration`` seconds of simulated time or ``laps`` laps of the path, whichever comes first
(parameters of the node ``bringup``; the flags override them), and every node shuts down cleanly.
"""

import argparse
from contextlib import contextmanager
import gc
import math
from pathlib import Path
import sys
import time

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from lhd_smpc.nodes.kinematic_sim import KinematicSim
from lhd_smpc.nodes.parameters import NodeParameters, ParameterError, ParamSpec
from lhd_smpc.nodes.path_planner import PathPlanner
from lhd_smpc.nodes.runner import (DEFAULT_EXECUTOR, EXECUTORS, make_executor,
                                   NO_SIGNAL_HANDLERS, StopSignals)
from lhd_smpc.nodes.slip_estimator import SlipEstimator
from lhd_smpc.nodes.switching_mpc import SwitchingMpc
from lhd_smpc.nodes.tracking_error import TrackingError
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args

# Creation order: the path is latched before anyone needs it; the simulator last, so its
# first state finds every consumer listening.
NODE_TYPES = (('path_planner', PathPlanner), ('slip_estimator', SlipEstimator),
              ('tracking_error', TrackingError), ('switching_mpc', SwitchingMpc),
              ('kinematic_sim', KinematicSim))

SPECS = (
    ParamSpec('duration', 400.0, 'end of the scenario in simulated time; 0: no limit', 's',
              low=0.0),
    ParamSpec('laps', 0.0, 'end of the scenario in laps of the path; 0: no limit', low=0.0),
    ParamSpec('progress_period', 50.0, 'print progress every this much simulated time; 0: '
              'never', 's', low=0.0),
    ParamSpec('executor', DEFAULT_EXECUTOR, 'executor of the loop: events (rclpy.experimental.'
              'EventsExecutor) or single_threaded (rclpy SingleThreadedExecutor)',
              choices=EXECUTORS, read_only=True),
)


def config_path(name):
    """Return the path of ``config/<name>``: installed (ament index) or in the source tree."""
    try:
        installed = Path(get_package_share_directory('lhd_smpc')) / 'config' / name
        if installed.is_file():
            return installed
    except (PackageNotFoundError, OSError):  # not installed, or no ament prefix at all
        pass
    source = Path(__file__).resolve().parents[2] / 'config' / name
    if not source.is_file():
        raise FileNotFoundError(f'config: no {name} installed or in {source.parent}')
    return source


class Bringup(Node):
    """Hold the end condition of a scenario (node ``bringup``) beside the five loop nodes."""

    def __init__(self, parameter_overrides=(), **kwargs):
        # On the wall clock whatever the scenario's use_sim_time: nothing here reads the clock,
        # and a /clock subscription would be one more callback per simulated step.
        super().__init__('bringup', parameter_overrides=[
            Parameter('use_sim_time', value=False), *parameter_overrides], **kwargs)
        self.parameters = NodeParameters(self, SPECS)


class Loop:
    """
    The five nodes of one closed loop, created in ``context`` and spun on one executor.

    The loop is their lifecycle manager: each node is created with ``autostart`` false, then
    configured and activated in :data:`NODE_TYPES` order (the path latched first, the simulator
    last), as Nav2's lifecycle_manager brings a stack up.

    :param overrides: ``{node_name: [rclpy.parameter.Parameter, ...]}`` applied over the
        parameter files of the context
    :param extra_nodes: more nodes to spin on the same executor (a recorder, say)
    :param executor: ``'events'`` or ``'single_threaded'`` (:data:`EXECUTORS`); ``None``: the
        ``bringup`` node's ``executor`` parameter
    """

    def __init__(self, context, overrides=None, extra_nodes=(), executor=None):
        overrides = overrides or {}
        self.context = context
        self.nodes = {}
        try:
            self.bringup = Bringup(context=context,
                                   parameter_overrides=overrides.get('bringup', []))
            for name, node_type in NODE_TYPES:
                self.nodes[name] = node_type(
                    context=context, parameter_overrides=[
                        *overrides.get(name, []), Parameter('autostart', value=False)])
            for name, node in self.nodes.items():
                for transition in (node.trigger_configure, node.trigger_activate):
                    if transition() != TransitionCallbackReturn.SUCCESS:
                        raise RuntimeError(f'{name}: {transition.__name__} failed')
        except Exception:
            self.destroy()
            raise
        self.executor_kind = executor or self.bringup.parameters.values['executor']
        self.executor = make_executor(self.executor_kind, context)
        for node in (self.bringup, *self.nodes.values(), *extra_nodes):
            self.executor.add_node(node)

    @property
    def sim_time(self):
        """Return the simulated time since the start [s]."""
        return self.nodes['kinematic_sim'].sim.time

    @property
    def laps(self):
        """Laps of the reference path driven so far."""
        path = self.nodes['path_planner'].path
        return self.nodes['kinematic_sim'].sim.distance / path.length if path else 0.0

    def run(self, duration=None, laps=None, progress=None, wall_timeout=math.inf, stop=None):
        """
        Spin until ``duration`` [s] of simulated time or ``laps`` laps (0: no limit) have passed.

        Both default to the ``bringup`` node's parameters. ``progress(loop)`` is called every
        ``progress_period`` simulated seconds. A :class:`~lhd_smpc.nodes.runner.StopSignals`
        ``stop`` ends the run after the callback in progress once a signal came. Return the wall
        time spent [s].
        """
        values = self.bringup.parameters.values
        duration = values['duration'] if duration is None else duration
        laps = values['laps'] if laps is None else laps
        period = values['progress_period']
        next_report = period
        start = time.perf_counter()
        while self.context.ok() and not (stop is not None and stop.requested):
            if duration and self.sim_time >= duration - 1e-9:
                break
            if laps and self.laps >= laps:
                break
            if time.perf_counter() - start > wall_timeout:
                raise TimeoutError(f'wall_timeout: {wall_timeout} s passed at t_sim = '
                                   f'{self.sim_time:.1f} s')
            self.executor.spin_once(timeout_sec=0.1)
            if progress is not None and period and self.sim_time >= next_report:
                progress(self)
                next_report += period
        return time.perf_counter() - start

    def destroy(self):
        """Destroy every node of the loop (idempotent)."""
        executor = getattr(self, 'executor', None)
        if executor is not None:
            executor.shutdown()
            self.executor = None
        for node in list(self.nodes.values()) + [getattr(self, 'bringup', None)]:
            if node is not None:
                node.destroy_node()
        self.nodes = {}
        self.bringup = None


@contextmanager
def isolated_loop(config, overrides=None, extra_nodes=None, ros_args=(), executor=None):
    """
    Run a :class:`Loop` in a ``rclpy.Context`` of its own, shut down on leaving the block.

    :param config: the scenario's parameter file
    :param overrides: ``{node_name: {parameter: value}}`` over the file
    :param extra_nodes: ``extra_nodes(context) -> [node, ...]`` to spin beside the loop (a
        recorder, say); destroyed with it
    :param ros_args: more ROS arguments (``['--log-level', 'warn']``, say)
    :param executor: the :class:`Loop`'s executor (``None``: the ``bringup`` parameter)
    :return: ``(loop, extra nodes)``
    """
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(config), *ros_args], context=context)
    loop = None
    extras = []
    try:
        extras = list(extra_nodes(context)) if extra_nodes else []
        parameters = {node: [Parameter(name, value=value) for name, value in values.items()]
                      for node, values in (overrides or {}).items()}
        loop = Loop(context, parameters, extra_nodes=extras, executor=executor)
        yield loop, extras
    finally:
        if loop is not None:
            loop.destroy()
        for node in extras:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def ros_arguments(args, realtime=False):
    """Return ``args`` with the default parameter file(s) added where none is given."""
    args = list(args)
    if '--params-file' not in args:
        if '--ros-args' not in args:
            args.append('--ros-args')
        args += ['--params-file', str(config_path('paper_circle.yaml'))]
    if realtime:
        if '--ros-args' not in args:
            args.append('--ros-args')
        args += ['--params-file', str(config_path('realtime.yaml'))]
    return args


def main(args=None):
    """Run the closed loop in one process (console script ``bringup``)."""
    args = sys.argv[1:] if args is None else list(args)
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.split('\n\n')[1])
    parser.add_argument('--realtime', action='store_true',
                        help='simulator and MPC on timers instead of lockstep')
    parser.add_argument('--duration', type=float, help='simulated seconds (overrides the YAML)')
    parser.add_argument('--laps', type=float, help='laps of the path (overrides the YAML)')
    options = parser.parse_args(remove_ros_args(['bringup'] + args)[1:])
    rclpy.init(args=ros_arguments(args, options.realtime),
               signal_handler_options=NO_SIGNAL_HANDLERS)
    loop = None
    try:
        with StopSignals() as stop:
            loop = Loop(rclpy.get_default_context())
            logger = loop.bringup.get_logger()
            logger.info('loop up: ' + ', '.join(loop.nodes) + f' ({loop.executor_kind} '
                        'executor)')
            # What is alive now lives as long as the process: the cyclic garbage collector
            # no longer scans it (a full collection of the loaded modules took 40-150 ms).
            gc.freeze()
            wall = loop.run(options.duration, options.laps, stop=stop,
                            progress=lambda lp: logger.info(
                                f't_sim = {lp.sim_time:.0f} s, laps = {lp.laps:.2f}'))
        if stop.requested:
            return
        logger.info(f'scenario done: t_sim = {loop.sim_time:.1f} s in {wall:.1f} s wall '
                    f'({loop.sim_time / max(wall, 1e-9):.1f}x real time)')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as error:
        print(f'[bringup] refusing to start: {error}', file=sys.stderr)
        sys.exit(2)
    finally:
        if loop is not None:
            loop.destroy()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
