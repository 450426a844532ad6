"""
The trigger of the lazy bank of change hypotheses: a change detector and the replay buffer.

The bank of change hypotheses (:mod:`~lhd_smpc.estimation.bank`) costs the same whether or not
the slip changes. With ``EkfSettings.change_trigger > 0`` the main filter runs alone while its
innovations are white, and a detector on them (:meth:`ChangeTrigger.detect`) starts the bank
when they are not. The bank started then is the one that would have run all along: the
:class:`ChangeTrigger` buffers the last ``change_window`` of measurements, inputs and the main
filter's posteriors, and the filter replays them through the bank (:meth:`TriggeredBank._replay`)
from the oldest (:meth:`ChangeTrigger.window`), starting each hypothesis at the onset and from
the state the always-running bank would have (the same start rule,
:func:`~lhd_smpc.estimation.bank.start_span`), so that its hypotheses, its weights and any
take-over in the window are those of the bank that never stopped, as long as no hypothesis older
than the window would have taken over. The bank then runs for at least ``change_window``, and
stops again once no new change is likely and no alternative onset weighs anything
(:data:`STOP_PROBABILITY`, :data:`NEGLIGIBLE`); its next start is rebuilt from the buffer again.

What differs from the bank that always runs: while the bank is stopped the estimate is the main
filter's. Its mean is the one the bank would give as long as a new change is less probable than
not (the estimate's rule, :mod:`~lhd_smpc.estimation.ekf`); its covariance lacks the spread of
the new-change hypotheses that the mixture carries (in steady state the bank's 3 sigma bound
on ``beta`` is 1.4-1.6x the main filter's, median), so the 3 sigma bound covers less; and
a change the detector catches after the bank would have taken it over is taken over at the
trigger, the estimates in between the main filter's (``python -m lhd_smpc.tools.benchmarks
ekf``, doc/benchmarks.md).

The detector is a two-sided CUSUM (Page's test) on two normalised innovations of the main
filter, each ``N(0, 1)`` and white while its model holds: the position innovation across the
course ``theta_f + beta`` (a step of the slip turns the course, eqs. 9, 10, so the track drifts
sideways from the prediction) and the heading innovation (a step of ``beta - alpha`` changes
the yaw rate, eq. 14). Each normalised innovation ``e`` is scaled to one second of data
(``e sqrt(dt)``, so that the test reads the same at any measurement rate) and summed as
``g+ = max(0, g+ + e sqrt(dt) - k dt)``, ``g- = max(0, g- - e sqrt(dt) - k dt)``; the bank starts
when one of them exceeds ``change_trigger``.
"""

from collections import deque
import math

from lhd_smpc.estimation.bank import start_span
from lhd_smpc.estimation.process import BETA, THETA

# Drift k of the CUSUM per second: the mean normalised innovation (per square root of a second)
# it tolerates.
DRIFT = 1.0
# The bank stops when a new change is less probable than this and no alternative onset of a
# change taken over weighs more than NEGLIGIBLE.
STOP_PROBABILITY = 0.05
NEGLIGIBLE = 1e-6


class ChangeTrigger:
    """
    The detector on the main filter's innovations and the buffer of the last ``change_window``.

    :param threshold: the CUSUM bound (``EkfSettings.change_trigger``) [sqrt(s)]
    """

    def __init__(self, threshold):
        self.threshold = threshold
        self.entries = deque()
        self.clear()

    def clear(self):
        """Forget the buffer and the detector's sums."""
        self.entries.clear()
        self.restart()

    def restart(self):
        """Zero the detector's sums."""
        self.sums = [0.0, 0.0, 0.0, 0.0]

    def record(self, stamp, duration, z, held, state, covariance, newest, window):
        """
        Buffer a step; drop the steps older than ``window`` before it.

        :param state: the main filter's posterior at ``stamp`` (the state a hypothesis started
            there starts from), copied
        :param newest: the start of the newest hypothesis before the bank's start decision at
            ``stamp`` (``None``: the bank would start afresh)
        """
        entries = self.entries
        entries.append((stamp, duration, z, held, state, covariance, newest))
        limit = stamp - window - 1e-9
        while entries[0][0] < limit:
            entries.popleft()

    def window(self):
        """Return the buffered steps, oldest first (the replay the bank is rebuilt from)."""
        return list(self.entries)

    def detect(self, innovation, covariance, course, duration):
        """
        Add a fused innovation to the CUSUM sums; return whether the bank should start.

        :param innovation: ``z - H x`` of the prediction, (4,)
        :param covariance: its covariance ``S = H P H' + R``, (4, 4)
        :param course: ``theta_f + beta`` [rad]
        :param duration: the measurement interval ``dt`` [s]
        """
        y_x, y_y, y_theta, _ = innovation.tolist()
        (s_xx, s_xy, _, _), (_, s_yy, _, _), (_, _, s_tt, _), _ = covariance.tolist()
        sine, cosine = math.sin(course), math.cos(course)
        lateral = (cosine * y_y - sine * y_x) / math.sqrt(
            sine * sine * s_xx - 2.0 * sine * cosine * s_xy + cosine * cosine * s_yy)
        heading = y_theta / math.sqrt(s_tt)
        root, drift = math.sqrt(duration), DRIFT * duration
        sums = self.sums
        fired = False
        for index, value in enumerate((lateral, -lateral, heading, -heading)):
            total = sums[index] + value * root - drift
            sums[index] = total if total > 0.0 else 0.0
            fired = fired or total > self.threshold
        return fired


class TriggeredBank:
    """
    The lazy bank of :class:`~lhd_smpc.estimation.ekf.SlipEKF` (``change_trigger > 0``).

    A part of the filter, kept here: it reads and sets the filter's main filter, bank and
    stamp, and runs its bank steps (``_propagate_bank``, ``_fuse_bank``,
    ``_update_hypotheses``) over the buffer.
    """

    def _configure_trigger(self, settings):
        """Start the lazy bank (stopped, an empty buffer) or end it, as ``settings`` say."""
        if settings.change_trigger > 0.0 and self.bank == 'vectorised':
            if self._trigger is None:
                self._trigger = ChangeTrigger(settings.change_trigger)
                self._clear_bank()
            self._trigger.threshold = settings.change_trigger
        else:
            self._trigger = None            # the bank that runs at every step

    def _clear_trigger(self):
        """Stop the lazy bank; drop its buffer and the start schedule it follows."""
        self._active = False
        self._dormant_newest = self._newest_before = None
        if self._trigger is not None:
            self._trigger.clear()

    def _triggered_hypotheses(self, duration, z, held, frozen, accepted, nis, evidence):
        """
        Step the lazy bank: run the bank, start it, or only buffer the step for it.

        While the bank runs (``_active``) it steps as always and stops when quiet (module
        docstring); while it does not, the detector reads the main filter's innovation, and
        if it fires the bank is rebuilt from the buffer and this step (:meth:`_replay`); else
        the start the bank would have made at this stamp is noted.

        :return: ``(accepted, nis, weights)`` of this step, as the bank's step returns them
        """
        settings = self.settings
        trigger = self._trigger
        filt = self._filter
        if frozen:
            self._clear_bank()
            return accepted, nis, self._update_hypotheses(duration, frozen, evidence)
        if self._active:
            weights = self._update_hypotheses(duration, False, evidence)
            newest = self._newest_before
            weights = self._stop_if_quiet(weights)
        elif accepted and trigger.detect(filt.y[:, 0], filt.S,
                                         float(filt.x[THETA, 0] + filt.x[BETA, 0]), duration):
            return self._replay(duration, z, held, accepted, nis)
        else:
            newest = self._dormant_newest
            if start_span(self.stamp, newest, settings.change_interval, duration) is not None:
                self._dormant_newest = self.stamp
            weights = None
        trigger.record(self.stamp, duration, z, held, filt.x[:, 0].copy(), filt.P.copy(),
                       newest, settings.change_window)
        return accepted, nis, weights

    def _stop_if_quiet(self, weights):
        """
        Stop the bank if no new change is likely and no alternative onset weighs anything.

        Not before it ran for ``change_window`` since it started: what fired the detector is in
        the data of the hypotheses now, which need that long to weigh it.
        """
        bank = self._bank
        if self._change_probability >= STOP_PROBABILITY or \
                self.stamp - self._started < self.settings.change_window:
            return weights
        fresh = bank.fresh[bank.rows()].tolist()
        if any(weight > NEGLIGIBLE for weight, new in zip(weights[1:], fresh)
               if not new):
            return weights
        self._dormant_newest = bank.newest()
        bank.clear()
        self._active = False
        self._change_probability = 0.0
        self._trigger.restart()
        return None

    def _replay(self, duration, z, held, accepted, nis):
        """
        Rebuild the bank from the buffered steps and this one, as if it had run all along.

        The main filter goes back to its posterior at the oldest buffered step, the bank starts
        there as it would have (the newest start before it buffered), and every later step is
        stepped through the bank, this one last.

        :return: ``(accepted, nis, weights)`` of this step
        """
        trigger = self._trigger
        filt = self._filter
        stamp = self.stamp
        steps = trigger.window() + [(stamp, duration, z, held, filt.x[:, 0].copy(),
                                     filt.P.copy(), self._dormant_newest)]
        trigger.clear()
        self._active = True
        self._started = stamp
        self._bank.clear()
        window = self.settings.change_window
        for index, (when, interval, fix, inputs, state, covariance, newest) in enumerate(steps):
            self.stamp = when
            propagated = None if not index else self._propagate_bank(interval, inputs, False)
            evidence = None
            if propagated is not None:
                accepted, nis, evidence = self._fuse_bank(interval, fix, propagated)
            else:
                # No hypothesis yet: the main filter is the one buffered (or just stepped).
                filt.x, filt.P = state.reshape(-1, 1).copy(), covariance.copy()
            weights = self._update_hypotheses(interval, False, evidence, newest)
            trigger.record(when, interval, fix, inputs, filt.x[:, 0].copy(), filt.P.copy(),
                           self._newest_before, window)
        trigger.restart()
        return accepted, nis, self._stop_if_quiet(weights)
