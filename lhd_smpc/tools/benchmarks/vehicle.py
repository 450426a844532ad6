"""
Benchmark the simulator: a 400 s drive (the paper scenario's length) at several RK4 steps.

The drive holds an articulation-rate command per control period T_s = 0.2 s (a slow sine, as a
tracking controller would send) under the paper's "harsh switching" slip profile, through
:class:`lhd_smpc.vehicle.Simulator` (the node's and the closed loop's path) and through the
bare :func:`lhd_smpc.vehicle.integrate`. The error column is the final position against a run
at a quarter of the step.
"""

import math
import time

from lhd_smpc.slip import paper_harsh_switching, slip_profile
from lhd_smpc.vehicle import integrate, Simulator, VehicleParams
import numpy as np

DURATION = 400.0
PERIOD = 0.2


def _commands():
    count = int(round(DURATION / PERIOD))
    return [0.3 * math.sin(0.05 * k) for k in range(count)]


def drive_simulator(dt, commands):
    """Drive the :class:`Simulator` through ``commands``; return (final state, wall time)."""
    sim = Simulator(VehicleParams(), state=(0.0, 0.0, 0.0, 0.0),
                    slip=slip_profile(paper_harsh_switching(DURATION)), dt=dt)
    start = time.perf_counter()
    for u in commands:
        sim.advance(u, PERIOD)
    return sim.state, time.perf_counter() - start


def drive_integrate(dt, commands):
    """Drive :func:`integrate` (constant slip 0.03) through ``commands``; same return."""
    params = VehicleParams()
    state = np.zeros(4)
    start = time.perf_counter()
    for u in commands:
        state, _ = integrate(state, 2.0, u, 0.03, 0.03, PERIOD, params, dt=dt)
    return state, time.perf_counter() - start


def main():
    """Print the table."""
    commands = _commands()
    print(f'{DURATION:.0f} s drive, v = 2 m/s, command held per {PERIOD} s, '
          'paper harsh-switching slip\n')
    print('| path | dt [s] | RK4 steps | wall [s] | us / step | real-time factor | '
          'position error vs dt/4 [m] |')
    print('|---|---|---|---|---|---|---|')
    for name, drive in (('Simulator.advance', drive_simulator), ('integrate', drive_integrate)):
        for dt in (0.01, 0.005, 0.02):
            state, wall = drive(dt, commands)
            reference, _ = drive(dt / 4, commands)
            steps = int(round(DURATION / dt))
            error = float(np.hypot(*(state[:2] - reference[:2])))
            print(f'| {name} | {dt:g} | {steps} | {wall:.3f} | {1e6 * wall / steps:.2f} | '
                  f'{DURATION / wall:.0f}x | {error:.2e} |')


if __name__ == '__main__':
    main()
