"""
Benchmark the MPC step while the speed changes: stop-and-go and reverse on a straight line.

The plant (:class:`lhd_smpc.vehicle.Simulator`, slip 0.03 rad) drives along the x axis with its
heading 0 under the profile 2 m/s, a ramp to 0, 5 s standing, a ramp to -1.5 m/s (reverse), a
ramp to 0, a ramp back to 2 m/s (:class:`lhd_smpc.speed.SpeedProfile`); the path is the x axis
along the heading, so the errors are ``e_d = y``, ``e_h = theta + beta`` and
``e_c = kappa_ss`` in both directions. Every ``T_s`` the switching MPC steps with the signed
speed. Rows: the latency of :meth:`lhd_smpc.switching.SwitchingController.step` at a constant
2 m/s, then over the profile the first time (each speed on the ``speed_tolerance`` grid set up
once: the rebuild is in these steps), the first time after :meth:`SwitchingController.prepare`
(the grid within ``speed_range`` set up ahead, as the switching_mpc node does when it
configures; its time and the resident memory it adds are printed), the second time (every build
kept), and with the builds dropped before every step (the cost of a rebuild at every speed
change). Target: the step's
latency budget of 10 ms (5 % of ``T_s`` = 0.2 s) at p99.
"""

import os
import time

from lhd_smpc import mpc as mpc_module
from lhd_smpc.mpc import MpcSettings
from lhd_smpc.speed import constant_profile, SpeedProfile
from lhd_smpc.switching import SwitchingController, SwitchingSettings
from lhd_smpc.vehicle import Simulator, steady_state_curvature, VehicleParams
import numpy as np

PERIOD = 0.2
SLIP = 0.03
PROFILE = SpeedProfile('time', (0.0, 10.0, 14.0, 19.0, 24.0, 34.0, 37.0, 42.0, 60.0),
                       (2.0, 2.0, 0.0, 0.0, -1.5, -1.5, 0.0, 2.0, 2.0))
BUDGET_MS = 10.0


def _loop(controller, profile, duration, drop_builds=False):
    params = controller.params
    sim = Simulator(params, state=(0.0, 0.3, 0.0, 0.0), speed=profile(0.0, 0.0),
                    slip=lambda t, x, y, d: (SLIP, SLIP))
    latencies, rebuilt, iterations = [], 0, []
    preview = np.zeros(controller.mpc_settings.prediction_horizon)
    for _ in range(int(round(duration / PERIOD))):
        x, y, theta, gamma = sim.state
        errors = np.array((y, theta + SLIP,
                           float(steady_state_curvature(gamma, SLIP, SLIP, params))))
        if drop_builds:
            for mpc in controller.controllers:
                mpc._builds.clear()
        models = [mpc.model for mpc in controller.controllers]
        start = time.perf_counter()
        result = controller.step(errors, gamma, sim.speed, preview, SLIP, SLIP)
        latencies.append(time.perf_counter() - start)
        switched = sum(a is not mpc.model for a, mpc in zip(models, controller.controllers))
        rebuilt += switched
        if switched:
            iterations.append(result.iterations)
        sim.speed = profile.over(PERIOD, sim.time, sim.distance, sim.speed)
        sim.advance(result.u, PERIOD)
    return np.array(latencies), rebuilt, abs(sim.state[1]), iterations


def _resident_bytes():
    """Return this process's resident memory [bytes] (Linux ``/proc``; 0 elsewhere)."""
    try:
        with open('/proc/self/statm') as stream:
            return int(stream.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')
    except (OSError, ValueError, IndexError):
        return 0


def main():
    """Print the latency rows."""
    params = VehicleParams()
    print(f'Straight line, slip {SLIP} rad, T_s {PERIOD} s, N_p 10, N_c 5, speed_tolerance '
          f'{MpcSettings().speed_tolerance} m/s; profile {list(PROFILE.values)} m/s at '
          f'{list(PROFILE.breaks)} s. Budget {BUDGET_MS:g} ms at p99.\n')
    print('| run | steps | QP builds switched | OSQP iterations at a switch, p50 / max | '
          'p50 [us] | p99 [us] | max [us] | final |e_d| [m] |')
    print('|---|---|---|---|---|---|---|---|')
    duration = PROFILE.breaks[-1]
    runs = [('constant 2 m/s', constant_profile(2.0), False, 1)]
    runs += [('profile, first time (builds set up)', PROFILE, False, 1),
             ('profile, first time, prepared', PROFILE, False, 0),
             ('profile, second time (builds kept)', PROFILE, False, 2),
             ('profile, builds dropped every step', PROFILE, True, 1)]
    prepared = ''
    for label, profile, drop, passes in runs:
        controller = SwitchingController(MpcSettings(), SwitchingSettings(), params)
        if passes == 0:  # prepared ahead, then one pass
            resident, start = _resident_bytes(), time.perf_counter()
            builds = controller.prepare()
            elapsed, added = time.perf_counter() - start, _resident_bytes() - resident
            prepared = (f'prepare(): {builds} builds ({len(controller.controllers)} modes, '
                        f'speed_range {list(controller.mpc_settings.speed_range)} m/s) in '
                        f'{elapsed * 1e3:.0f} ms, resident memory +{added / 2**20:.1f} MiB')
            passes = 1
        for _ in range(passes):
            latencies, switched, final, iterations = _loop(controller, profile, duration, drop)
        at_switch = (f'{np.median(iterations):.0f} / {max(iterations)}' if iterations
                     else '-')
        print(f'| {label} | {latencies.size} | {switched} | {at_switch} | '
              f'{np.percentile(latencies, 50) * 1e6:.0f} | '
              f'{np.percentile(latencies, 99) * 1e6:.0f} | {latencies.max() * 1e6:.0f} | '
              f'{final:.3f} |')
    print(f'\n{prepared}. At most {mpc_module.SPEED_BUILDS} builds are kept per mode.')


if __name__ == '__main__':
    main()
