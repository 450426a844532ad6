"""
Faults: odometry flooding the controller at 1 kHz (real time, ``trigger: timer``).

A separate process publishes ``odom`` at 1 kHz and the other inputs of switching_mpc at their
normal 50 Hz, stamped with the wall clock (:func:`lhd_smpc.tools.benchmarks.flood.run_flood`, the
code of ``python -m lhd_smpc.tools.benchmarks flood``). The controller runs on its timer at ``T_s =
0.2 s`` in this process. However many odom messages the machine manages to deliver, the flood must
not starve the controller: every timer step publishes one finite command computed from fresh inputs
(none stale, the QP solved), the timer keeps stepping, and the resident memory does not grow.

The rates, periods, latencies and CPU share depend on the machine and are printed by the
benchmark with their targets; here they are printed only. The bounds below hold on a loaded
2-core machine: a step computed from inputs older than ``INPUT_TIMEOUT`` (5 s) would mean the
flood held the other inputs back, and half the timer steps of the wall time leaves room for a
process the machine did not run for a while.
"""

import math

from lhd_smpc.tools.benchmarks.flood import PERIOD, run_flood
import numpy as np
from rclpy.parameter import Parameter

FLOOD_TIME = 8.0         # measured [s]
WARMUP = 2.0             # flooded before the measurement starts [s]
INPUT_TIMEOUT = 5.0      # input_timeout and slip_timeout of the controller [s]
RSS_GROWTH = 2.0         # [MB]


def test_odom_flood_keeps_a_fresh_command_every_timer_step_and_memory_flat(context, executor):
    result = run_flood(context, executor, FLOOD_TIME, warmup=WARMUP, parameters=[
        Parameter('input_timeout', value=INPUT_TIMEOUT),
        Parameter('slip_timeout', value=INPUT_TIMEOUT)])
    periods, latencies = result.periods * 1e3, result.latencies * 1e3
    print(f'flood: {result.odom} odom in {result.wall:.1f} s '
          f'({result.odom / result.wall:.0f} Hz) received; {result.steps} timer steps, '
          f'{result.commands} commands; periods {periods.min():.1f}..{periods.max():.1f} ms; '
          f'latency p50 {np.median(latencies):.2f} ms, max {latencies.max():.2f} ms; RSS '
          f'{result.rss_start:.1f} -> {result.rss_end:.1f} MB; CPU '
          f'{100.0 * result.cpu / result.wall:.0f} %; {result.publisher}')
    assert result.wall > 0.5 * FLOOD_TIME
    assert result.odom > 0
    # The timer keeps stepping through the flood, and every step publishes one command.
    assert result.steps >= 0.5 * result.wall / PERIOD
    assert result.commands == result.steps
    # Every command finite and computed by the MPC from fresh inputs: the node commands
    # exactly 0.0 only when an input is stale or a step is refused.
    assert len(result.received) == result.commands
    assert all(math.isfinite(u) and u != 0.0 for u in result.received), result.received
    assert result.stale == [] and result.fallback == ''
    assert result.rss_growth < RSS_GROWTH                  # [MB]: memory does not grow
