"""
The switching_mpc node's actuator identification streams and report, saturation and step timing.

The identification itself is :class:`lhd_smpc.identification.OnlineIdentification`, kept by the
controller in use (the switching MPC or pure pursuit, ``controller``), which fits its first
estimate inside a step, before the command (``IdentifiesActuator.first_fit``, with
``actuator_identification``), and every later one once a step's command is out
(``IdentifiesActuator.after_step``): :func:`observe_rate` gives it the
``joint_states`` velocity, :func:`identification_values` shows its last fit in the
diagnostics; :func:`saturation_kinds` names the bounds a saturated step sits on.
:class:`StepTiming` keeps the measured timer periods and the compute latency
of the last ``TIMING_WINDOW`` steps.
"""

from collections import deque

from lhd_smpc.nodes.conversions import joint_state_of
import numpy as np

#: Steps whose period and latency are kept for the statistics.
TIMING_WINDOW = 600
#: Distance to a bound that counts as on it [rad/s, rad].
SATURATION_TOLERANCE = 1e-4


def observe_rate(controller, msg, stamp, joint_name):
    """Give the ``joint_states`` velocity of ``joint_name`` at ``stamp`` to ``controller``."""
    try:
        gamma, rate = joint_state_of(msg, joint_name, velocity=True)
    except ValueError:
        return  # a joint_states without velocity: nothing to identify from
    controller.observe_rate(stamp, rate, gamma)


def identification_values(controller):
    """
    Return the last fit of ``controller``'s identification: ``{key: text}``, or ``{}``.

    The fit is made at the identification's own cadence by the controller (the first estimate
    inside a step with ``actuator_identification``, every other fit after a step's command,
    with ``actuator_identification`` false too), never here: the status timer only reports it.
    """
    estimate = controller.identifier.estimate
    if estimate is None:
        return {}
    return {'identified_time_constant_s': f'{estimate.time_constant:.3f}',
            'identified_delay_s': f'{estimate.delay:.3f}',
            'identification_residual_rad_s': f'{estimate.residual:.2g}'}


def saturation_kinds(result, gamma, params):
    """
    Return the bounds a saturated step sits on: ``['rate']``, ``['articulation']``, both or none.

    :param result: the step's result (``saturated``, ``u``)
    :param gamma: the articulation the step leads to (MPC: the predicted next one; pure
        pursuit: its target)
    :param params: the node's ``gamma_rate_max``, ``gamma_min`` and ``gamma_max``
    """
    kinds = []
    if result.saturated:
        if abs(result.u) >= params['gamma_rate_max'] - SATURATION_TOLERANCE:
            kinds.append('rate')
        if gamma >= params['gamma_max'] - SATURATION_TOLERANCE or \
                gamma <= params['gamma_min'] + SATURATION_TOLERANCE:
            kinds.append('articulation')
    return kinds


class StepTiming:
    """
    The measured control periods and compute latencies of the last ``window`` steps.

    :param window: number of steps kept (memory stays bounded)
    """

    def __init__(self, window=TIMING_WINDOW):
        self.periods = deque(maxlen=window)      # [s], between successive timer steps
        self.latencies = deque(maxlen=window)    # [s], trigger to published command
        self.last_start = None

    def start(self, now):
        """Record the start of a timer step at node-clock time ``now`` [s]."""
        if self.last_start is not None and now > self.last_start:
            self.periods.append(now - self.last_start)
        self.last_start = now

    def reset(self):
        """Forget the last start (the timer was re-created or stopped)."""
        self.last_start = None

    def clear(self):
        """Forget every period and latency (a new measurement starts)."""
        self.periods.clear()
        self.latencies.clear()
        self.last_start = None

    def summary(self):
        """Return ``{key: text}`` for the diagnostics: period min/max, latency p50/p99/max."""
        values = {}
        if self.periods:
            periods = np.asarray(self.periods) * 1e3
            values.update({'period_ms_min': f'{periods.min():.2f}',
                           'period_ms_max': f'{periods.max():.2f}'})
        if self.latencies:
            latencies = np.asarray(self.latencies) * 1e3
            p50, p99 = np.percentile(latencies, (50.0, 99.0))
            values.update({'latency_ms_p50': f'{p50:.2f}', 'latency_ms_p99': f'{p99:.2f}',
                           'latency_ms_max': f'{latencies.max():.2f}'})
        return values
