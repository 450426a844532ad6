"""
The closed loop without ROS: the same core objects and the same order of work as the nodes.

One control period ``T_s`` per step, as the lockstep loop over ROS does it:

1. the simulator's state is measured (with its seeded noise) at ``t_k``;
2. the slip EKF fuses the measurement (``slip_estimator``);
3. the error coordinates and the reference preview are computed (``tracking_error``);
4. the controller answers (``switching_mpc``: switching MPC or pure pursuit);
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
benchmarks use it, and the report checks the ROS loop against it.
"""

from dataclasses import dataclass
import math
import time

from lhd_smpc.ekf import SlipEKF
from lhd_smpc.localization import Localization
from lhd_smpc.metrics import Trace
from lhd_smpc.path import build_path, curvature_from_poses
from lhd_smpc.settings import (actuator_params, controllers, ekf_settings, load_parameters,
                               localization_settings, measurement_noise, path_spec,
                               projection_settings, slip_profile_of, vehicle_params)
from lhd_smpc.tracking import Tracker
from lhd_smpc.vehicle import Simulator
import numpy as np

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
    """A run of :func:`run`: its trace, the path, and the wall time it took [s]."""

    trace: Trace
    path: object
    wall_time: float

    @property
    def real_time_factor(self):
        """Return the simulated time over the wall time."""
        return (self.trace.t[-1] - self.trace.t[0]) / max(self.wall_time, 1e-12)


def run(parameters, duration=None):
    """
    Run the closed loop of ``parameters`` (``{node_name: {parameter: value}}``).

    :param duration: simulated seconds; default the ``bringup`` node's ``duration``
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
    sim = Simulator(plant, state=(sim_values['initial.x'], sim_values['initial.y'],
                                  sim_values['initial.yaw'], sim_values['initial.articulation']),
                    speed=sim_values['speed'], slip=slip_profile_of(sim_values),
                    dt=sim_values['integration_step'], actuator=actuator_params(sim_values))
    noise = measurement_noise(sim_values)
    localization = Localization(localization_settings(sim_values))
    path = build_path(path_spec(parameters['path_planner']))
    estimator = SlipEKF(plant, ekf_settings(parameters['slip_estimator']))
    projection = projection_settings(tracking_values)
    model = vehicle_params(tracking_values)
    tracker = Tracker(path, model, tracking_values['definition'], projection)
    truth = Tracker(path, plant, 'paper', projection)
    controller, pursuit = controllers(mpc_values)
    use_pursuit = mpc_values['controller'] == 'pure_pursuit'
    horizon = int(tracking_values['prediction_horizon'])
    min_speed, preview_speed = tracking_values['min_speed'], tracking_values['preview_speed']

    records = []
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
        localization.push(stamp, noise.apply(state), sim.speed, applied)
        for sample in localization.deliver(stamp):
            estimate = estimator.step(*sample)
            controller.observe_rate(sample[0], sample[3])
            latest = sample
        u, mode = 0.0, math.nan  # nothing measured yet: hold the articulation
        if latest is not None and estimate is not None:
            beta_hat, alpha_hat = estimate.beta, estimate.alpha
            # The measurement as Python floats (the same values, cheaper to pass on one by one).
            x, y, theta, gamma = latest[1].tolist()
            errors = tracker.update(x, y, theta, gamma, alpha_hat, beta_hat)
            speed = sim.speed if abs(sim.speed) >= min_speed else preview_speed
            _, xy, heading, _ = tracker.preview(speed, period, horizon)
            if use_pursuit:
                u = pursuit.step(latest[1][:3], gamma, xy, alpha_hat, beta_hat, sim.speed,
                                 now=stamp, measured_at=latest[0]).u
            else:
                result = controller.step(errors.as_array(), gamma, sim.speed,
                                         curvature_from_poses(xy, heading), alpha_hat,
                                         beta_hat, now=stamp, measured_at=latest[0])
                u, mode = result.u, result.mode
        else:
            beta_hat = alpha_hat = math.nan
        records.append((t, *state.tolist(), u, mode, sim.alpha, sim.beta, alpha_hat,
                        beta_hat))
        if k < steps:
            for _ in range(pieces - 1):
                applied = sim.advance(u, piece)
                localization.push(stamp_of(sim.time), noise.apply(sim.state), sim.speed,
                                  applied)
                for sample in localization.deliver(stamp_of(sim.time)):
                    estimate = estimator.step(*sample)
                    controller.observe_rate(sample[0], sample[3])
                    latest = sample
            applied = sim.advance(u, piece)
    wall = time.perf_counter() - start
    rows = np.full((steps + 1, 14), math.nan)
    rows[:, :11] = records
    # Evaluation, outside the timed loop: the true errors of the true states (as the report
    # computes them for the ROS runs).
    for row in rows:
        _, x, y, theta, gamma, _, _, alpha, beta = row[:9]
        true_errors = truth.update(x, y, theta, gamma, alpha, beta)
        row[11:] = true_errors.e_d, true_errors.e_h, true_errors.e_c
    names = ('t', 'x', 'y', 'theta', 'gamma', 'u', 'mode', 'alpha', 'beta', 'alpha_hat',
             'beta_hat', 'e_d', 'e_h', 'e_c')
    trace = Trace(**{name: rows[:, index] for index, name in enumerate(names)})
    return ScenarioResult(trace=trace, path=path, wall_time=wall)
