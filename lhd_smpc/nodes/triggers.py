"""
When the switching_mpc node steps: its ``trigger`` (one of :data:`TRIGGERS`).

- ``timer`` runs every ``control_period`` on the node clock with the newest inputs (the
  ``tracking_error`` and ``tracking_reference`` of the newest stamp both came for); the age of
  the odometry when the timer fires (up to one odometry period) is part of the latency.
- ``input`` (lockstep) fires once per new ``tracking_error`` stamp when the ``tracking_reference``
  of that very stamp and the ``joint_states`` and ``odom`` of that stamp (within
  ``sync_tolerance``) are there, and takes that stamp as "now": the simulator waits for the
  answer, so the measurement's age is 0. A stamp less than ``control_period`` after the last one
  answered is a measurement between two control instants and is skipped
  (:class:`ControlInstants`): one command per period whatever the odometry rate.
- ``event`` (real time) fires as ``input`` does, on the arrival of the inputs of a control
  instant, but "now" is the node clock, so the actuator compensation predicts from the
  measurement stamp to now + ``actuator_delay`` (its age included); and a watchdog on the node
  clock, a timer of ``control_period + watchdog_margin`` restarted at every answered control
  instant, steps as the timer trigger does when none was answered for that long (the newest
  inputs; 0.0 and an ERROR once an input is older than its timeout), and again every
  ``control_period + watchdog_margin`` while none comes.

With a ``sync_tolerance`` the last :data:`SYNC_HISTORY` stamps of each synchronised input but
``tracking_reference`` (of the very stamp) are kept and the one nearest the ``tracking_error``
stamp is paired (:class:`~lhd_smpc.nodes.sync.StampSync` ``nearest``): a chain lagging more
than ``sync_tolerance`` behind the odometry still pairs.
"""

import math

#: Values of the ``trigger`` parameter.
TRIGGERS = ('timer', 'input', 'event')
#: The triggers that step on the synchronised inputs of a control instant.
SYNCED = ('input', 'event')
#: Stamps of each partner input kept to pair the nearest (with a sync_tolerance): 0.32 s of
#: 50 Hz odometry.
SYNC_HISTORY = 16
# Stamps and spacings equal within this [s]: integer nanoseconds (the least margin).
STAMP_TOLERANCE = 1e-6


def timer_period(values):
    """Return the period [s] of the node's timer for ``values['trigger']`` (``None``: none)."""
    if values['trigger'] == 'input':
        return None
    margin = values['watchdog_margin'] if values['trigger'] == 'event' else 0.0
    return float(values['control_period']) + float(margin)


class ControlInstants:
    """
    Which synchronised states are control instants: one per ``control_period``.

    A state less than ``control_period`` after the last one answered (less half the states'
    spacing: at 50 Hz 0.19999 s is 0.2 s) is a measurement between two control instants.
    """

    def __init__(self):
        self.skipped = 0   # states between two control instants
        self.reset()

    def reset(self):
        """Start over (a source restarted): the next state is a control instant."""
        self.answered = -math.inf  # stamp of the last state answered [s]
        self.last_skipped = None   # stamp of the last state skipped [s]
        self._last, self._spacing = None, 0.0

    def take(self, stamp, period):
        """Return whether the state at ``stamp`` [s] is a control instant (and count it)."""
        if self._last is not None and stamp > self._last:
            self._spacing = stamp - self._last
        self._last = stamp
        tolerance = max(STAMP_TOLERANCE, 0.5 * min(self._spacing, period))
        if stamp < self.answered + period - tolerance:
            self.skipped += 1
            self.last_skipped = stamp
            return False
        self.answered = stamp
        return True
