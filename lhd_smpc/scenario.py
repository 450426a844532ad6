"""
The closed loop without ROS: the same core objects and the same order of work as the nodes.

One control period ``T_s`` per step, as the lockstep loop over ROS does it:

1. the simulator's state is measured (with its seeded noise) at ``t_k``;
2. the slip EKF fuses the measurement (``slip_estimator``, which also publishes the filtered
   pose, ``odometry/filtered``);
3. the error coordinates and the reference preview are computed (``tracking_error``) from the
   filtered pose (``pose_source: filtered``, the node default), the fix where the gate took it
   and the prediction where not (``gated``), or the fix (``raw``), with the measured
   articulation;
4. the controller answers (``switching_mpc``: switching MPC or pure pursuit, which steers
   from the same pose as step 3), or commands 0
   once the vehicle is past the end of an open path (``goal_reached``); the first estimate of
   the actuator identification (with ``actuator_identification``) is fitted inside the step,
   before its command, and acts at once
   (:meth:`lhd_smpc.identification.IdentifiesActuator.first_fit`); every later fit runs once
   the command is out, if one is due
   (:meth:`lhd_smpc.identification.IdentifiesActuator.after_step`), for the next steps;
5. the simulator advances ``T_s`` with that articulation rate held (``kinematic_sim``); with
   ``measurements_per_command`` N > 1 it does so in N equal pieces, and the EKF fuses the
   measurement at the end of each piece but the last (which is step 1 of the next period).

The plant is the simulator's (its ``actuator_time_constant`` and ``actuator_delay``,
:mod:`lhd_smpc.actuator`), and the measurements go through its localisation faults
(``localization.*``, :mod:`lhd_smpc.localization`): the EKF fuses each measurement when it is
delivered, and steps 3 and 4 work on the newest one delivered (nothing delivered yet: the
command is 0). With both off, every measurement is delivered at once: the paper's loop.

Every object is built by :mod:`lhd_smpc.settings` from the parameter files the nodes read, so
``run(load_parameters(...))`` is the ROS scenario without the transport: the tests and the
benchmarks use it, and the report checks the ROS loop against it. Given ``poses`` (the
``reference_path`` message's positions and headings), the path is rebuilt from them as
tracking_error does (its ``closed`` and ``closed_tolerance``) instead of built from the
path_planner's parameters.
"""

from dataclasses import dataclass
import math
import time

from lhd_smpc.direction import DEFAULT_CUSP_TOLERANCE, heading_curvature, RouteTracker
from lhd_smpc.estimation.ekf import SlipEKF
from lhd_smpc.estimation.estimate import filtered_pose, gated_pose
from lhd_smpc.localization import Localization
from lhd_smpc.metrics import Trace
from lhd_smpc.path import build_path
from lhd_smpc.route import DEFAULT_CLOSED_TOLERANCE
from lhd_smpc.settings import (actuator_params, controllers, DEFAULT_POSE_SOURCE, ekf_settings,
                               load_parameters, localization_settings, measurement_noise,
                               path_spec, planner_route, projection_settings, slip_profile_of,
                               speed_profile_of, vehicle_params)
from lhd_smpc.tracking import Tracker
from lhd_smpc.vehicle import Simulator
import numpy as np


@dataclass(frozen=True)
class _Stop:
    """The command past the end of an open path: 0 (switching_mpc on ``goal_reached``)."""

    u: float = 0.0


_ZERO = _Stop()

NODE_NAMES = ('path_planner', 'kinematic_sim', 'slip_estimator', 'tracking_error',
              'switching_mpc', 'bringup')


def stamp_of(seconds):
    """Return ``seconds`` as a ROS stamp carries it: to the nanosecond, ``sec + 1e-9 nanosec``."""
    nanoseconds = int(round(seconds * 1e9))
    return nanoseconds // 1_000_000_000 + 1e-9 * (nanoseconds % 1_000_000_000)


def scenario_parameters(config_dir, *scenario_files):
    """Return the node parameters of a scenario: each node's defaults, then the files given."""
    defaults = [f'{config_dir}/{name}.yaml' for name in NODE_NAMES if name != 'bringup']
    return load_parameters(*defaults, *scenario_files, nodes=NODE_NAMES)


@dataclass
class ScenarioResult:
    """
    A run of :func:`run`: its trace, the path, the wall time it took [s], and the goal.

    ``goal_reached_at`` is when the vehicle passed the end of an open path [s], ``None`` if it
    did not; ``segment`` the route segment tracked at each sample, ``route`` the
    :class:`lhd_smpc.direction.RouteTracker` (its ``paths`` per segment).
    """

    trace: Trace
    path: object
    wall_time: float
    goal_reached_at: object = None
    segment: object = None
    route: object = None

    @property
    def real_time_factor(self):
        """Return the simulated time over the wall time."""
        return (self.trace.t[-1] - self.trace.t[0]) / max(self.wall_time, 1e-12)


def run(parameters, duration=None, measurement_transform=None, poses=None):
    """
    Run the closed loop of ``parameters`` (``{node_name: {parameter: value}}``).

    :param duration: simulated seconds; default the ``bringup`` node's ``duration``
    :param measurement_transform: ``f(t, z) -> z``, applied to every measurement ``z = [x_f,
        y_f, theta_f, gamma]`` after the noise (a test's localisation glitch, say); ``None``:
        the measurements as the simulator's noise leaves them
    :param poses: ``(xy, yaw)`` of a published path to rebuild as tracking_error does, or
        ``None`` (the path_planner's path)
    :return: :class:`ScenarioResult` with one sample per control period
    """
    sim_values = parameters['kinematic_sim']
    tracking_values = parameters['tracking_error']
    mpc_values = parameters['switching_mpc']
    if duration is None:
        duration = float(parameters['bringup'].get('duration', 400.0))
    period = float(sim_values['control_period'])
    steps = int(round(duration / period))
    pieces = int(sim_values['measurements_per_command'])
    piece = period / pieces

    plant = vehicle_params(sim_values)
    profile = speed_profile_of(sim_values)
    varying = sim_values.get('speed_profile.type', 'constant') != 'constant'
    sim = Simulator(plant, state=(sim_values['initial.x'], sim_values['initial.y'],
                                  sim_values['initial.yaw'], sim_values['initial.articulation']),
                    speed=profile(0.0, 0.0) if varying else sim_values['speed'],
                    slip=slip_profile_of(sim_values), dt=sim_values['integration_step'],
                    actuator=actuator_params(sim_values))
    noise = measurement_noise(sim_values)
    localization = Localization(localization_settings(sim_values))
    estimator = SlipEKF(plant, ekf_settings(parameters['slip_estimator']))
    projection = projection_settings(tracking_values)
    model = vehicle_params(tracking_values)
    if poses is None and parameters['path_planner']['path.type'] == 'route':
        planned = planner_route(parameters['path_planner'])
        poses = planned.xy, planned.yaw
    if poses is None:
        route = RouteTracker.from_path(build_path(path_spec(parameters['path_planner'])), model,
                                       tracking_values['definition'], projection)
    else:
        route = RouteTracker(
            *poses, model, tracking_values['definition'], projection,
            tracking_values.get('closed', 'auto'),
            tracking_values.get('closed_tolerance', DEFAULT_CLOSED_TOLERANCE),
            tracking_values.get('cusp_tolerance', DEFAULT_CUSP_TOLERANCE),
            tracking_values['min_speed'])
    # The true errors on the segment the controller tracked at each step.
    truth = [Tracker(path, plant, 'paper', projection) for path in route.paths]
    controller, pursuit = controllers(mpc_values)
    use_pursuit = mpc_values['controller'] == 'pure_pursuit'
    active = pursuit if use_pursuit else controller  # takes the rates, for its identification
    horizon = int(tracking_values['prediction_horizon'])
    pose_source = tracking_values.get('pose_source', DEFAULT_POSE_SOURCE)
    if measurement_transform is None:
        def measure(_t, state):
            return noise.apply(state)
    else:
        def measure(t, state):
            return np.asarray(measurement_transform(t, noise.apply(state)), dtype=float)
    min_speed, preview_speed = tracking_values['min_speed'], tracking_values['preview_speed']

    records = []
    segments = []
    goal_reached_at = None
    # The articulation rate the EKF is given: the mean applied over the last interval, as
    # kinematic_sim publishes it (not the rate of its last RK4 step, 0 on an articulation bound).
    applied = 0.0
    # The newest measurement delivered (stamp, [x, y, theta, gamma], speed, rate) and the
    # slip estimate after it: the localisation may deliver late, or not at all.
    latest, estimate = None, None
    start = time.perf_counter()
    for k in range(steps + 1):
        t = sim.time
        state = sim.state
        stamp = stamp_of(t)  # what the nodes see (the paper scenario's stamps start at 0)
        localization.push(stamp, measure(t, state), sim.speed, applied)
        for sample in localization.deliver(stamp):
            estimate = estimator.step(*sample)
            active.observe_rate(sample[0], sample[3], sample[1][3])
            latest = sample
        u, mode = 0.0, math.nan  # nothing measured yet: hold the articulation
        if latest is not None and estimate is not None:
            beta_hat, alpha_hat = estimate.beta, estimate.alpha
            measured_at, measured, speed_then, applied_then = latest
            # The measurement as Python floats (the same values, cheaper to pass on one by one).
            x, y, theta, gamma = measured.tolist()
            if pose_source == 'filtered':
                pose = filtered_pose(estimate, speed_then, applied_then, plant)
                x, y, theta = pose.x, pose.y, pose.yaw
            elif pose_source == 'gated':
                pose = gated_pose(estimate, measured, speed_then, applied_then, plant,
                                  estimator.settings)
                x, y, theta = pose.x, pose.y, pose.yaw
            errors = route.update(x, y, theta, gamma, alpha_hat, beta_hat, sim.speed)
            _, xy, heading, _ = route.preview(sim.speed, period, horizon, preview_speed,
                                              min_speed)
            if goal_reached_at is None and route.goal_reached:
                goal_reached_at = t
            if goal_reached_at is not None:
                pass  # past the end of an open path: command 0
            elif use_pursuit:
                u = pursuit.step((x, y, theta), gamma, xy, alpha_hat, beta_hat, sim.speed,
                                 now=stamp, measured_at=measured_at).u
                pursuit.after_step(stamp)
            else:
                result = controller.step(errors.as_array(), gamma, sim.speed,
                                         heading_curvature(xy, heading), alpha_hat, beta_hat,
                                         now=stamp, measured_at=measured_at)
                u, mode = result.u, result.mode
                controller.after_step(stamp)
        else:
            beta_hat = alpha_hat = math.nan
        segments.append(route.index)
        records.append((t, *state.tolist(), u, mode, sim.alpha, sim.beta, alpha_hat,
                        beta_hat))
        if k < steps:
            for index in range(pieces):
                if varying:  # the plant's speed over the next piece, at its middle
                    sim.speed = profile.over(piece, sim.time, sim.distance, sim.speed)
                if index == pieces - 1:
                    break
                applied = sim.advance(u, piece)
                localization.push(stamp_of(sim.time), measure(sim.time, sim.state), sim.speed,
                                  applied)
                for sample in localization.deliver(stamp_of(sim.time)):
                    estimate = estimator.step(*sample)
                    active.observe_rate(sample[0], sample[3], sample[1][3])
                    latest = sample
            applied = sim.advance(u, piece)
    wall = time.perf_counter() - start
    rows = np.full((steps + 1, 14), math.nan)
    rows[:, :11] = records
    # Evaluation, outside the timed loop: the true errors of the true states (as the report
    # computes them for the ROS runs).
    for row, segment in zip(rows, segments):
        _, x, y, theta, gamma, _, _, alpha, beta = row[:9]
        true_errors = truth[segment].update(x, y, theta, gamma, alpha, beta)
        row[11:] = true_errors.e_d, true_errors.e_h, true_errors.e_c
    names = ('t', 'x', 'y', 'theta', 'gamma', 'u', 'mode', 'alpha', 'beta', 'alpha_hat',
             'beta_hat', 'e_d', 'e_h', 'e_c')
    trace = Trace(**{name: rows[:, index] for index, name in enumerate(names)})
    return ScenarioResult(trace=trace, path=route.paths[0] if len(route.paths) == 1 else
                          route.paths, wall_time=wall, goal_reached_at=goal_reached_at,
                          segment=np.array(segments), route=route)
