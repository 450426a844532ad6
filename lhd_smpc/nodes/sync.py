"""
Stamp synchronisation of a node's inputs.

:class:`StampOrder` keeps each stream's stamps in order and notices a source that restarted;
:class:`StampSync` fires once per stamp when the inputs agree (the lockstep loop is
deterministic); :class:`StampPairs` pairs the outputs one node publishes for one stamp on two
topics (a timer step takes the newest stamp that both came for).
"""

import math
import time

import numpy as np


class StampSync:
    """
    Collect the latest message of several inputs; fire once per stamp when they agree.

    ``update(key, stamp, value)`` stores a value. The callback ``fire(stamp, values)`` runs when
    the ``primary`` input holds a stamp newer than the last fired one and every other required
    input holds a stamp within ``tolerance`` seconds of it. With ``tolerance = 0`` (the lockstep
    simulation, where every stream carries the simulator's stamp) the loop is deterministic.
    A callback that returns ``False`` could not use the set (no path yet, say): the stamp is not
    consumed, and the same stamp fires again when an input arrives anew (the simulator
    re-publishes a state nobody answered).

    With ``history`` > 1 and ``tolerance = 0``, the last ``history`` stamps of every input are
    kept, and each primary stamp newer than the last fired fires in order once every partner
    holds that very stamp, also when the next primary came first (a lockstep burst whose
    streams interleave between processes); ``values`` then holds the partners of that stamp.
    A primary stamp passed by a later one that fired is dropped (counted in ``passed``). With a
    tolerance the newest values are paired, as with ``history = 1``.

    ``repeat(stamp)``, if given, runs when the primary comes again with the stamp last fired
    and the value it fired with, in lockstep (``tolerance = 0``): the simulator re-publishes a
    state nobody answered, and a node that answered it already sends its answer again (the one
    downstream may have restarted and missed it). Any other primary of the stamp last fired is
    not that state again: in lockstep one with another value, and with a tolerance (real time,
    where no one re-publishes a state) every one, is a second source on the topic (another node
    of the same stamps in the DDS domain, say). It is dropped (nothing stored, fired or
    repeated) and ``conflict(stamp)``, if given, runs: one stamp, one answer.
    """

    def __init__(self, primary, others, fire, tolerance=0.0, history=1, repeat=None,
                 conflict=None, exact=(), nearest=1):
        self.primary = primary
        self.nearest = int(nearest)
        self.required = set(others)
        self.exact = set(exact)
        self.tolerance = tolerance
        self.history = int(history)
        self._fire = fire
        self._repeat = repeat
        self._conflict = conflict
        self._fired_value = None  # the primary's value last fired
        self.latest = {}
        self._recent = {}  # key -> {stamp: value}, insertion ordered, at most history
        self._near = {}    # partner -> {stamp: value}, insertion ordered, at most nearest
        self.last_fired = -math.inf
        self.passed = 0    # primary stamps dropped unfired because a later one fired

    def update(self, key, stamp, value):
        """Store ``value`` of input ``key`` at ``stamp`` [s]; fire if the set is complete."""
        if self.conflicts(key, stamp, value):
            if self._conflict is not None:
                self._conflict(stamp)
            return
        if key == self.primary and stamp == self.last_fired and self._repeat is not None:
            self._repeat(stamp)
        self.latest[key] = (stamp, value)
        if self.history > 1:
            recent = self._recent.setdefault(key, {})
            recent.pop(stamp, None)
            recent[stamp] = value
            if len(recent) > self.history:
                del recent[next(iter(recent))]
        if self.nearest > 1 and key != self.primary and key not in self.exact:
            near = self._near.setdefault(key, {})
            near.pop(stamp, None)
            near[stamp] = value
            if len(near) > self.nearest:
                del near[next(iter(near))]
        self.try_fire()

    def conflicts(self, key, stamp, value):
        """Return whether ``value`` is a primary of the stamp last fired but not its repeat."""
        return key == self.primary and stamp == self.last_fired and (
            self.tolerance > 0.0 or not same_value(value, self._fired_value))

    def try_fire(self):
        """Fire if the primary is new and the required inputs agree with it; return whether."""
        if self.history > 1 and self.tolerance == 0.0:
            return self._try_fire_history()
        if self.primary not in self.latest:
            return False
        stamp, _ = self.latest[self.primary]
        if stamp <= self.last_fired:
            return False
        values = {key: value for key, (_, value) in self.latest.items()}
        for key in self.required:
            tolerance = 0.0 if key in self.exact else self.tolerance
            if key not in self.latest:
                return False
            if key in self._near and self.tolerance > 0.0:
                near = self._near[key]
                partner = min(near, key=lambda kept: abs(kept - stamp))
                values[key] = near[partner]
            else:
                partner = self.latest[key][0]
            if abs(partner - stamp) > tolerance:
                return False
        if self._fire(stamp, values) is False:
            return False
        self.last_fired = stamp
        self._fired_value = values[self.primary]
        return True

    def _try_fire_history(self):
        pending = sorted(stamp for stamp in self._recent.get(self.primary, {})
                         if stamp > self.last_fired)
        fired = False
        for stamp in pending:  # ascending: each fired stamp is below the next
            if not all(stamp in self._recent.get(key, {}) for key in self.required):
                continue
            values = {key: value for key, (_, value) in self.latest.items()}
            values[self.primary] = self._recent[self.primary][stamp]
            values.update((key, self._recent[key][stamp]) for key in self.required)
            if self._fire(stamp, values) is False:
                return fired
            self.passed += sum(1 for other in pending if self.last_fired < other < stamp)
            self.last_fired = stamp
            self._fired_value = values[self.primary]
            fired = True
        return fired

    def reset(self):
        """Forget everything (after a restart of an upstream node, or a reset)."""
        self.latest.clear()
        self._recent.clear()
        self._near.clear()
        self.last_fired = -math.inf
        self._fired_value = None


class StampPairs:
    """
    The last ``history`` values of inputs that one node publishes per stamp, paired by stamp.

    ``tracking_error`` and ``tracking_reference`` of one state come on two topics, one after
    the other: a step on a timer between the two would pair the new errors with the previous
    reference. :meth:`newest` gives the newest stamp that every input came for.

    :param keys: the inputs
    :param history: stamps kept per input
    """

    def __init__(self, keys, history=4):
        self.keys = tuple(keys)
        self.history = int(history)
        self._values = {key: {} for key in self.keys}

    def update(self, key, stamp, value):
        """Store ``value`` of input ``key`` (one of :attr:`keys`) at ``stamp`` [s]."""
        recent = self._values[key]
        recent.pop(stamp, None)
        recent[stamp] = value
        if len(recent) > self.history:
            del recent[next(iter(recent))]

    def newest(self):
        """Return ``(stamp, {key: value})`` of the newest stamp of every input, or ``None``."""
        common = set.intersection(*(set(values) for values in self._values.values()))
        if not common:
            return None
        stamp = max(common)
        return stamp, {key: values[stamp] for key, values in self._values.items()}

    def reset(self):
        """Forget everything (a restart of the source)."""
        for values in self._values.values():
            values.clear()


def conflict_reason(topic, stamp):
    """Return the rejection reason of a ``topic`` message that conflicts at ``stamp`` [s]."""
    return (f'{topic}: stamp {stamp:.9f} s came again after it was answered, and not as the '
            'lockstep simulator re-publishing that state (sync_tolerance 0, the same values): '
            'dropped, answered once (a second publisher on the topic?)')


def same_value(first, second):
    """Return whether two stored input values are equal (tuples, numpy arrays, messages)."""
    if isinstance(first, (tuple, list)) and isinstance(second, (tuple, list)):
        return len(first) == len(second) and all(map(same_value, first, second))
    if isinstance(first, np.ndarray) or isinstance(second, np.ndarray):
        return np.array_equal(first, second)
    return bool(first == second)


class StampOrder:
    """
    Keep each input stream's stamps in order, and notice a source that restarted.

    A stamp older than the newest accepted one of its stream is refused. When a stream sends only
    older stamps for longer than ``restart_after`` seconds of wall time, its source restarted
    with a new timeline: the history of every stream is forgotten and the stamp accepted.
    A repeated stamp (the simulator re-sending a state) is accepted.
    """

    ACCEPT, REJECT, RESTART = 'accept', 'reject', 'restart'

    def __init__(self):
        self.last = {}       # stream -> newest accepted stamp [s]
        self._accepted = {}  # stream -> monotonic time of its last acceptance [s]

    def check(self, kind, stamp, restart_after):
        """Return ``ACCEPT``, ``REJECT`` (out of order) or ``RESTART`` (accepted, all cleared)."""
        now = time.monotonic()
        last = self.last.get(kind)
        verdict = self.ACCEPT
        if last is not None and stamp < last:
            if now - self._accepted.get(kind, now) <= restart_after:
                return self.REJECT
            self.clear()
            verdict = self.RESTART
        self.last[kind] = stamp
        self._accepted[kind] = now
        return verdict

    def clear(self):
        """Forget every stream's history (in place: ``last`` stays the same dict)."""
        self.last.clear()
        self._accepted.clear()
