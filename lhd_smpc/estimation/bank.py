"""
The bank of change hypotheses of the slip EKF: its storage, gate, batched update and mixture.

Slip steps (the paper's "harsh switching" between slip sets) are not a random walk. A small
random walk keeps the steady estimate precise, and a bank of hypothesis filters catches the
steps: every ``change_interval`` a copy of the main filter is started with the slip covariance
widened by ``slip_jump_std`` ("the slip changed just now"), and each copy's innovations are
scored against the main filter's; its posterior odds start at the prior (:func:`prior`). The
hypotheses are the main filter on other states, predicted together with it in one batch
(:func:`~lhd_smpc.estimation.process.transition_batch`) and gated and updated together with it
(:meth:`HypothesisBank.fuse`), so the main filter and ten of them cost a few numpy calls, not
eleven filters. The
decisions (take-over, the estimate of the mixture) are the filter's:
:class:`~lhd_smpc.estimation.ekf.SlipEKF`; when the bank runs only on a suspected change, its
start rule (:func:`start_span`) lets it be rebuilt as it would have run
(:mod:`~lhd_smpc.estimation.trigger`).
"""

import math

from lhd_smpc.estimation.process import (MEASUREMENT_SIZE, SLIP, STATE_SIZE, THETA, tie_rows,
                                         wrap, wrap_array)
import numpy as np

# An alternative onset of a change taken over lives this many change_window.
ALTERNATIVE_LIFETIME = 2.0


def prior(rate, span):
    """
    Return the log prior odds of a step in ``span`` seconds at ``rate`` steps/s.

    Against "no step" over the window, a step in the span alone has the odds
    ``(1 - exp(-rate span)) / exp(-rate span) = exp(rate span) - 1`` (Poisson), about
    ``rate span`` for a short span. A hypothesis covers the onsets since the previous one,
    so its prior follows the time between them, whatever the measurement rate. A Python float
    ``span`` is computed with ``math`` (no numpy per-call cost), else with numpy.
    """
    if isinstance(span, float):
        log, expm1 = math.log, math.expm1
    else:
        log, expm1, span = np.log, np.expm1, np.asarray(span, dtype=float)
    return log(expm1(rate * span))


def start_span(stamp, newest, interval, duration):
    """
    Return the span of the hypothesis a bank starts at ``stamp``, ``None`` if it starts none.

    One starts when ``interval`` has passed since the ``newest`` start; it covers the onsets
    since that one (:func:`prior`), or ``interval`` or one measurement interval ``duration``,
    whichever is longer, when the bank starts afresh (``newest`` ``None``).
    """
    if newest is None:
        return float(max(interval, duration))
    if stamp - newest < interval - 1e-9:
        return None
    return float(stamp - newest)


def gate_terms(covariance, noise, innovation):
    """
    Return ``(y' S^-1 y, log det S)`` for ``S = covariance[:4, :4] + diag(noise)``.

    The 4 x 4 Cholesky factor ``S = L L'`` written out on Python floats (at this size a numpy
    call costs more than the arithmetic): ``y' S^-1 y = |L^-1 y|^2``, ``log det S = 2 sum log
    L_ii``. Falls back to numpy if ``S`` is not numerically positive definite.
    """
    (s00, s01, s02, s03), (_, s11, s12, s13), (_, _, s22, s23), (_, _, _, s33) = \
        covariance[:MEASUREMENT_SIZE, :MEASUREMENT_SIZE].tolist()
    r0, r1, r2, r3 = noise.tolist()
    y0, y1, y2, y3 = innovation.tolist()
    try:
        l00 = math.sqrt(s00 + r0)
        l10, l20, l30 = s01 / l00, s02 / l00, s03 / l00
        l11 = math.sqrt(s11 + r1 - l10 * l10)
        l21, l31 = (s12 - l20 * l10) / l11, (s13 - l30 * l10) / l11
        l22 = math.sqrt(s22 + r2 - l20 * l20 - l21 * l21)
        l32 = (s23 - l30 * l20 - l31 * l21) / l22
        l33 = math.sqrt(s33 + r3 - l30 * l30 - l31 * l31 - l32 * l32)
        w0 = y0 / l00
        w1 = (y1 - l10 * w0) / l11
        w2 = (y2 - l20 * w0 - l21 * w1) / l22
        w3 = (y3 - l30 * w0 - l31 * w1 - l32 * w2) / l33
        return (w0 * w0 + w1 * w1 + w2 * w2 + w3 * w3,
                2.0 * (math.log(l00) + math.log(l11) + math.log(l22) + math.log(l33)))
    except (ValueError, ZeroDivisionError):
        matrix = covariance[:MEASUREMENT_SIZE, :MEASUREMENT_SIZE] + np.diag(noise)
        return (float(innovation @ np.linalg.solve(matrix, innovation)),
                math.log(np.linalg.det(matrix)))


def mixture(weights, states, covariances):
    """
    Moment-match a Gaussian mixture: return its mean and covariance.

    The heading components are unwrapped around the heaviest component's before averaging.

    :param weights: ``(K,)``, summing to 1
    :param states: ``(K, 6)``
    :param covariances: ``(K, 6, 6)``
    """
    return _mixture(np.asarray(weights, dtype=float), np.array(states, dtype=float),
                    np.asarray(covariances, dtype=float))


def _mixture(weights, states, covariances, mean_weights=None):
    """
    :func:`mixture` on arrays; ``states`` is changed (its headings unwrapped).

    With ``mean_weights`` the mean is theirs, and the covariance the mixture's mean square
    error about it.
    """
    mean_weights = weights if mean_weights is None else mean_weights
    headings = states[:, THETA].tolist()
    if max(headings) - min(headings) >= math.pi:
        # Else every heading is within pi of the reference already.
        reference = states[int(mean_weights.argmax()), THETA]
        states[:, THETA] = reference + wrap_array(states[:, THETA] - reference)
    mean = mean_weights @ states
    spread = states - mean
    count = len(weights)
    covariance = (weights @ covariances.reshape(count, -1)).reshape(STATE_SIZE, STATE_SIZE) + (
        (weights[:, None] * spread).T @ spread)
    mean[THETA] = wrap(float(mean[THETA]))
    return mean, 0.5 * (covariance + covariance.T)


class HypothesisBank:
    """
    The change hypotheses: rows ``first .. last - 1`` of arrays kept between steps.

    Row ``i`` is the hypothesis "the slip stepped at ``starts[i]``" (in the ``spans[i]`` seconds
    up to it): its filter state, covariance and log posterior odds against the main filter (prior
    included), oldest first;
    ``fresh[i]`` tells a new change (started from the main filter) from an alternative onset of
    the change the main filter took over (``SlipEKF._take_over``). Row ``first - 1`` is
    kept free for the main filter, so that the main filter and the hypotheses form one stack
    without copying (:meth:`with_main`).
    """

    def __init__(self, capacity=16):
        self._allocate(capacity)
        self._noise_cache = None

    def _allocate(self, capacity):
        self.starts = np.zeros(capacity + 1)
        self.states = np.zeros((capacity + 1, STATE_SIZE))
        self.covariances = np.zeros((capacity + 1, STATE_SIZE, STATE_SIZE))
        self.log_odds = np.zeros(capacity + 1)
        self.fresh = np.zeros(capacity + 1, dtype=bool)
        self.spans = np.zeros(capacity + 1)
        self.first = self.last = 1

    def __len__(self):
        return self.last - self.first

    def rows(self):
        """Return the slice of the hypotheses."""
        return slice(self.first, self.last)

    def clear(self):
        """Drop every hypothesis."""
        self.first = self.last = 1

    def drop_older(self, stamp, window):
        """
        Drop the new changes started more than ``window`` before ``stamp``.

        Alternative onsets are dropped at twice that age: they describe the onset of the
        change the main filter took over, which the data keep refining after the new changes
        of that time would have expired.
        """
        first, last = self.first, self.last
        if first == last or stamp - self.starts[first] <= window + 1e-9:
            return                                  # the usual case: the oldest is young
        if first + 1 == last or stamp - self.starts[first + 1] <= window + 1e-9:
            # The next oldest is young, and with it every later row: only the oldest expired
            # if it is a new change (or an alternative onset as old as twice the window).
            if self.fresh[first] or stamp - self.starts[first] > ALTERNATIVE_LIFETIME * window \
                    + 1e-9:
                self.first += 1
            return
        rows = self.rows()
        # On Python floats (a few rows: cheaper than numpy's calls), the same comparisons.
        fresh_limit, alternative_limit = window + 1e-9, ALTERNATIVE_LIFETIME * window + 1e-9
        keep = [stamp - start <= (fresh_limit if fresh else alternative_limit)
                for start, fresh in zip(self.starts[rows].tolist(), self.fresh[rows].tolist())]
        if all(keep):
            return
        leading = keep.index(True) if True in keep else 0   # the first kept row
        if leading and all(keep[leading:]):
            self.first += leading                   # only the oldest rows expired
        else:
            self.keep(np.array(keep))

    def with_main(self, state, covariance=None):
        """Put the main filter in the row before the hypotheses; return the rows of both."""
        self.states[self.first - 1] = state
        if covariance is not None:
            self.covariances[self.first - 1] = covariance
        return slice(self.first - 1, self.last)

    def _arrays(self):
        """Return the per-row arrays."""
        return self.starts, self.states, self.covariances, self.log_odds, self.fresh, self.spans

    def keep(self, mask):
        """Keep the rows where ``mask`` (over the rows) is true, in their order."""
        count = int(np.count_nonzero(mask))
        for array in self._arrays():
            array[self.first:self.first + count] = array[self.rows()][mask]
        self.last = self.first + count
        if not count:
            self.clear()

    def insert(self, start, state, covariance, log_odds, fresh, span=0.0):
        """
        Add a row; the rows stay ordered by start (``span``: see :func:`prior`).

        :return: the index of the row
        """
        if self.last == len(self.starts):
            count, first = len(self), self.first
            if first > 1:
                for array in self._arrays():
                    array[1:1 + count] = array[first:self.last]
            else:
                old = self._arrays()
                self._allocate(2 * len(self.starts))
                for array, values in zip(self._arrays(), old):
                    array[1:1 + count] = values[first:first + count]
            self.first, self.last = 1, 1 + count
        last = self.last
        if last == self.first or start >= self.starts[last - 1]:
            row = last                              # the usual case: the newest, appended
        else:
            row = self.first + int(np.searchsorted(self.starts[self.rows()], start,
                                                   side='right'))
            for array in self._arrays():
                array[row + 1:last + 1] = array[row:last]
        self.starts[row] = start
        self.states[row] = state
        self.covariances[row] = covariance
        self.log_odds[row] = log_odds
        self.fresh[row] = fresh
        self.spans[row] = span
        self.last += 1
        return row

    def weights(self):
        """Posterior weights of [no change, hypothesis 1, ...], a list of Python floats."""
        # On Python floats (a few rows: cheaper than numpy's calls).
        log_odds = self.log_odds[self.rows()].tolist()
        top = max(log_odds, default=0.0)
        top = max(top, 0.0)
        weights = [math.exp(-top)] + [math.exp(value - top) for value in log_odds]
        total = math.fsum(weights)
        return [weight / total for weight in weights]

    def mixture(self, weights, state, covariance, mean_weights=None):
        """Return the :func:`mixture` of [the main filter's ``state``, ``covariance``, rows]."""
        rows = self.with_main(state, covariance)
        return _mixture(np.array(weights), self.states[rows].copy(), self.covariances[rows],
                        None if mean_weights is None else np.array(mean_weights))

    def fuse(self, rows, duration, z, states, jacobians, density, noise, gate, tied):
        """
        Finish the prediction of the main filter and every hypothesis and fuse ``z``, batched.

        ``rows`` are those of :meth:`with_main` (the main filter first, its state and covariance
        put there). ``P = F (P + Q_c dt / 2) F' + Q_c dt / 2`` (the trapezoidal ``Q_d`` of
        :func:`~lhd_smpc.estimation.process.discrete_process_noise`), then with ``S = H P H' +
        R`` the normalised innovation squared, the gate and the log-likelihood, and for the
        accepted rows ``K = P H' S^-1``, ``x += K y`` and ``P = (I - K H) P`` (symmetrised); for
        the main filter's row in the Joseph form ``P = (I - K H) P (I - K H)' + K R K'``, as its
        own update (``ekf._Filter.fuse``), with the products by ``H = [I 0]`` taken as what they
        are: ``A = (I - K H) P = P - K (H P)``, then ``A (I - K H)' + K R K' = A - (A H' - K R)
        K'``. The headings are not wrapped (only the innovations are): the mixture unwraps
        them.

        :param rows: the slice of the rows, the main filter's first
        :param states: the predicted states ``(K, 6)``
            (:func:`~lhd_smpc.estimation.process.transition_batch`)
        :param jacobians: their ``F`` ``(K, 6, 6)``
        :param density: the continuous process noise ``Q_c`` (6 x 6)
        :param noise: the measurement noise ``R`` (4 x 4, diagonal)
        :param gate: the bound on the normalised innovation squared
        :param tied: keep ``alpha = beta`` (the tied slip model)
        :return: ``(log_likelihoods, nis, accepted)`` of the rows: the log-likelihood of the
            innovation (without the constant, the innovation capped at the gate), its
            normalised square, and whether it passed the gate
        """
        noise_dt = self._noise_dt(duration, density)
        covariances = jacobians @ (self.covariances[rows] + noise_dt) @ \
            jacobians.transpose(0, 2, 1)
        covariances += noise_dt
        innovations = z - states[:, :MEASUREMENT_SIZE]
        headings = innovations[:, THETA].tolist()
        if max(headings) > math.pi or min(headings) <= -math.pi:
            innovations[:, THETA] = wrap_array(innovations[:, THETA])
        innovation_covariances = covariances[:, :MEASUREMENT_SIZE, :MEASUREMENT_SIZE] + noise
        inverses = np.linalg.inv(innovation_covariances)
        projected = covariances[:, :MEASUREMENT_SIZE, :]                  # H P
        transposed_gains = inverses @ projected                           # K' (K, 4, 6)
        weighted = innovations[:, None, :] @ inverses                     # y' S^-1
        nis = np.vecdot(weighted[:, 0], innovations)
        log_likelihoods = -0.5 * (np.minimum(nis, gate)
                                  + np.log(np.linalg.det(innovation_covariances)))
        accepted = nis <= gate
        passed = np.count_nonzero(accepted)
        if passed:
            gains = transposed_gains.transpose(0, 2, 1)
            updated = covariances - gains @ projected                     # A = (I - K H) P
            main = updated[0]                                             # Joseph form
            main -= (main[:, :MEASUREMENT_SIZE] - gains[0] * np.diagonal(noise)) @ \
                transposed_gains[0]                                       # A - (A H' - K R) K'
            moved = states + (weighted @ projected)[:, 0]                 # x + K y
            if passed == len(accepted):
                states, covariances = moved, updated
            else:
                states = np.where(accepted[:, None], moved, states)
                covariances = np.where(accepted[:, None, None], updated, covariances)
        if tied:
            tie_rows(states, covariances, accepted)
        self.states[rows] = states
        target = self.covariances[rows]
        np.add(covariances, covariances.transpose(0, 2, 1), out=target)
        target *= 0.5
        return log_likelihoods, nis, accepted

    def _noise_dt(self, duration, density):
        """Return ``Q_c dt / 2``, kept while the measurement interval and the density repeat."""
        cached = self._noise_cache
        if cached is None or cached[0] != duration or cached[1] is not density:
            cached = self._noise_cache = (duration, density, (0.5 * duration) * density)
        return cached[2]

    def new_change(self, weights):
        """Return the posterior probability of a new change: the weight of the fresh rows."""
        return float(np.dot(weights[1:], self.fresh[self.rows()]))

    def reprice(self, old_rate, new_rate):
        """Replace the prior of ``old_rate`` in the fresh rows' odds by that of ``new_rate``."""
        fresh = self.first + np.flatnonzero(self.fresh[self.rows()])
        spans = self.spans[fresh]
        self.log_odds[fresh] += prior(new_rate, spans) - prior(old_rate, spans)

    def newest(self, fallback=None):
        """Return the start of the newest hypothesis, ``fallback`` without one."""
        return float(self.starts[self.last - 1]) if len(self) else fallback

    def start(self, stamp, state, covariance, jump, rate, interval, duration, newest=None):
        """
        Start a new-change hypothesis at ``stamp`` if ``interval`` has passed since the newest.

        Its state is the main filter's, its covariance the main filter's with ``jump`` added to
        the slip block, its log odds the prior of a step at ``rate`` in the onsets since the
        newest hypothesis (:func:`start_span`).

        :param newest: the start of the newest hypothesis when the bank holds none (a bank
            rebuilt from a buffer: :mod:`~lhd_smpc.estimation.trigger`); ``None``: afresh
        :return: the log odds of the hypothesis started (the newest row), ``None`` if none was
        """
        span = start_span(stamp, self.newest(newest), interval, duration)
        if span is None:
            return None
        log_odds = prior(rate, span)
        row = self.insert(stamp, state, covariance, log_odds, True, span)
        self.covariances[row, SLIP, SLIP] += jump
        return log_odds

    def take(self, offset):
        """
        Remove the row at ``offset`` (it becomes the main filter); re-reference the odds to it.

        A fresh row is a new change: the alternative onsets of the previous change are dropped
        and the other fresh rows become the alternative onsets of this one. An alternative
        onset leaves the others as they are.

        :return: ``(start, state, covariance, log_odds, fresh)`` of the row taken, its log odds
            before the re-referencing
        """
        best = self.first + offset
        taken = (float(self.starts[best]), self.states[best].copy(),
                 self.covariances[best].copy(), self.log_odds[best], bool(self.fresh[best]))
        rows = self.rows()
        self.log_odds[rows] -= taken[3]
        keep = np.ones(len(self), dtype=bool)
        keep[offset] = False
        if taken[4]:
            keep &= self.fresh[rows]
            self.keep(keep)
            self.fresh[self.rows()] = False
        else:
            self.keep(keep)
        return taken
