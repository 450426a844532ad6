"""
Drive like an LHD (issue 17's targets) in the core loop, :func:`lhd_smpc.scenario.run`.

``python -m lhd_smpc.tools.benchmarks drive`` prints, each with its target, on the paper's
vehicle and controller (slip-aware switching MPC, N_p 10, T_s 0.2 s), 0.02 m position noise
and slip stepping from 0.02 to 0.04 rad:

- reverse at 1.5 m/s along a 10 m straight and a 90 deg arc of radius 12 m (the poses' heading
  against the travel): RMS and max ``|e_d|`` until the end of the route;
- the paper's closed circle published with and without its repeated first pose;
- stop-and-go on the circle: 2 m/s, a ramp to 0, 5 s standing, a ramp up;
- the LHD cycle of ``config/lhd_cycle.yaml``: max ``|e_d|`` per segment, the distance to each
  cusp when stopped.

The tests (``test/test_direction.py``, ``test_route.py``, ``test_speed.py``,
``test_route_file.py``) assert the same targets on the same scenarios, built here.
"""

import math

from lhd_smpc.metrics import segment_metrics, summarize
from lhd_smpc.nodes.bringup import config_path
from lhd_smpc.path import build_path
from lhd_smpc.scenario import run, scenario_parameters
from lhd_smpc.settings import path_spec
import numpy as np

ARC_RADIUS = 12.0


def paper_parameters(**overrides):
    """Return the paper circle scenario's parameters, ``overrides`` per node merged in."""
    config = config_path('paper_circle.yaml')
    parameters = scenario_parameters(str(config.parent), str(config))
    for node, values in overrides.items():
        parameters[node].update(values)
    return parameters


SLIP_STEP = {'slip.type': 'piecewise_time', 'slip.alpha_equal': True,
             'slip.times': [0.0, 8.0], 'slip.beta': [0.02, 0.04]}


def reverse_arc_poses(spacing=0.1):
    """Return the reverse route in travel order: 10 m along +x, a 90 deg left arc, r = 12 m."""
    straight = np.arange(0.0, 10.0, spacing)
    angles = np.arange(0.0, math.pi / 2 + 1e-9, spacing / ARC_RADIUS)
    xy = np.vstack((np.column_stack((straight, np.zeros_like(straight))),
                    np.column_stack((10.0 + ARC_RADIUS * np.sin(angles),
                                     ARC_RADIUS - ARC_RADIUS * np.cos(angles)))))
    travel = np.concatenate((np.zeros_like(straight), angles))
    return xy, travel + math.pi  # the vehicle heading points against the travel


def reverse_arc(controller='mpc', speed=-1.5):
    """Run the reverse route; return ``(result, rms, max)`` of ``e_d`` until its end."""
    parameters = paper_parameters(
        kinematic_sim={'speed': speed, 'initial.x': 0.0, 'initial.y': 0.0,
                       'initial.yaw': math.pi, **SLIP_STEP},
        switching_mpc={'speed': speed, 'controller': controller})
    result = run(parameters, duration=22.0, poses=reverse_arc_poses())
    end = result.goal_reached_at if result.goal_reached_at is not None else math.inf
    e_d = result.trace.e_d[result.trace.t < end]
    return result, math.sqrt(float(np.mean(e_d ** 2))), float(np.abs(e_d).max())


def closed_circle(repeated, closed='auto', duration=80.0):
    """Run the paper circle published with or without its repeated first pose."""
    parameters = paper_parameters(tracking_error={'closed': closed})
    xy, yaw = build_path(path_spec(parameters['path_planner'])).sample(0.1)
    poses = (xy, yaw) if repeated else (xy[:-1], yaw[:-1])
    return run(parameters, duration, poses=poses)


STOP_AND_GO = {'speed_profile.type': 'time',
               'speed_profile.breaks': [0.0, 20.0, 24.0, 29.0, 33.0],
               'speed_profile.values': [2.0, 2.0, 0.0, 0.0, 2.0],
               'slip.type': 'piecewise_time', 'slip.times': [0.0, 30.0],
               'slip.beta': [0.02, 0.04]}


def stop_and_go(duration=60.0):
    """Run the stop-and-go profile on the paper circle."""
    return run(paper_parameters(kinematic_sim=dict(STOP_AND_GO)), duration)


def lhd_cycle():
    """Run ``config/lhd_cycle.yaml``; return ``(result, per-segment metrics)``."""
    config = config_path('lhd_cycle.yaml')
    parameters = scenario_parameters(str(config.parent), str(config))
    parameters['path_planner']['path.route_file'] = str(config.parent / 'lhd_cycle_route.csv')
    result = run(parameters)
    route = result.route
    rows = segment_metrics(result.trace, result.segment, route.segment_ends(),
                           route.directions, result.goal_reached_at)
    return result, rows


def main():
    """Print the figures with their targets."""
    print('Core loop (lhd_smpc.scenario.run), slip-aware switching MPC, 0.02 m noise, slip '
          '0.02 -> 0.04 rad.\n')
    print('| scenario | figure | value | target |')
    print('|---|---|---|---|')
    _, rms, worst = reverse_arc()
    print(f'| reverse 1.5 m/s, straight + 90 deg arc r 12 m | RMS / max e_d [m] | '
          f'{rms:.4f} / {worst:.3f} | <= 0.05 / <= 0.15 |')
    _, rms, worst = reverse_arc('pure_pursuit')
    print(f'| the same, pure pursuit (lookahead 2 m) | RMS / max e_d [m] | {rms:.4f} / '
          f'{worst:.3f} | (baseline) |')
    repeated = summarize(closed_circle(True).trace)['rms_e_d_m']
    without = summarize(closed_circle(False).trace)['rms_e_d_m']
    forced = summarize(closed_circle(False, 'false').trace)['rms_e_d_m']
    print(f'| closed circle, 80 s: first pose repeated / not / not and closed: false | RMS e_d '
          f'[m] | {repeated:.4f} / {without:.4f} / {forced:.4f} | without = with |')
    trace = stop_and_go().trace
    metrics = summarize(trace)
    print(f'| stop-and-go 2 -> 0 (5 s) -> 2 m/s, 60 s | RMS e_d [m], max abs u [rad/s], '
          f'gamma violations | {metrics["rms_e_d_m"]:.4f}, {np.abs(trace.u).max():.3f}, '
          f'{metrics["gamma_violations"]} | <= 0.015, < 0.5, 0 |')
    _, rows = lhd_cycle()
    for number, row in enumerate(rows, start=1):
        cusp = row.get('cusp_distance_m')
        print(f'| LHD cycle segment {number} ({row["direction"]}) | max abs e_d [m]'
              + ('' if cusp is None else ', distance to its cusp [m]') + ' | '
              f'{row["max_e_d_m"]:.3f}' + ('' if cusp is None else f', {cusp:.3f}')
              + ' | <= 0.15' + ('' if cusp is None else ', <= 0.3') + ' |')


if __name__ == '__main__':
    main()
