"""
The deployed mode on the honest plant: timer trigger, 50 Hz odometry, the wall clock.

The five real nodes in one process (``bringup.Loop``) with ``realtime.yaml``: kinematic_sim on
its 50 Hz timer with the hydraulic actuator of ``realism_actuator.yaml`` (lag 0.3 s after a
0.1 s dead time, the controller told), switching_mpc on its own timer. The MPC must predict
through the dead time and the age of each measurement from the stamps (``compensated_s``),
report the identified actuator, and track the paper circle.
"""

import math

from lhd_smpc.nodes.bringup import config_path, Loop
from lhd_smpc.tools.soak import LoopMonitor
import numpy as np
import rclpy

DURATION = 16.0   # [s] of wall-clock time
SETTLE = 6.0      # [s] before the errors count


def test_deployed_mpc_tracks_the_hydraulic_actuator_on_the_wall_clock():
    context = rclpy.Context()
    files = ('paper_circle.yaml', 'realtime.yaml', 'realism_actuator.yaml')
    rclpy.init(args=['--ros-args'] + [arg for name in files
                                      for arg in ('--params-file', str(config_path(name)))],
               context=context)
    monitor = LoopMonitor(history=True, context=context)
    loop = None
    try:
        loop = Loop(context, extra_nodes=(monitor,))
        sim = loop.nodes['kinematic_sim']
        mpc = loop.nodes['switching_mpc']
        assert not sim.lockstep and mpc._params['trigger'] == 'timer'
        assert sim.sim.actuator is not None
        monitor.params = sim.sim.params
        monitor.set_path(loop.nodes['path_planner'].path)
        loop.run(duration=DURATION, laps=0.0, wall_timeout=4.0 * DURATION)
        samples = np.array(monitor.samples)
        t = samples[:, 0] - samples[0, 0]
        e_d = samples[t >= SETTLE, 1]
        assert e_d.size > 100, 'odometry must keep coming at 50 Hz'
        rms = float(np.sqrt(np.mean(e_d ** 2)))
        assert rms < 0.06, f'RMS e_d {rms:.3f} m on the wall clock'
        assert float(np.max(np.abs(e_d))) < 0.2
        assert not monitor.violations, monitor.violations
        values = mpc.diagnostics.values
        # Predicted over the dead time in use (identified, by default) plus a measured age:
        # from the stamps, not assumed.
        controller = mpc.controller
        assert controller.mpc_settings.actuator_delay > 0.05
        assert controller.compensated > controller.mpc_settings.actuator_delay
        assert math.isfinite(float(values['identified_time_constant_s']))
    finally:
        if loop is not None:
            loop.destroy()
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)
