"""StampSync without a node: history, passed stamps, refused sets, tolerance."""

from lhd_smpc.nodes.sync import StampPairs, StampSync
import numpy as np


def _sync(**kwargs):
    fired = []
    sync = StampSync('odom', ['joints'], lambda stamp, values: fired.append(
        (stamp, values['odom'], values['joints'])), **kwargs)
    return sync, fired


def test_with_a_history_an_interleaved_burst_fires_every_stamp_in_order():
    sync, fired = _sync(history=10)
    for stamp in (1.0, 1.1):
        sync.update('odom', stamp, f'o{stamp}')
    for stamp in (1.0, 1.1):
        sync.update('joints', stamp, f'j{stamp}')
    assert fired == [(1.0, 'o1.0', 'j1.0'), (1.1, 'o1.1', 'j1.1')]
    assert sync.passed == 0
    # Newest only (history 1): the first measurement of the burst is lost.
    sync, fired = _sync()
    for kind in ('odom', 'joints'):
        for stamp in (1.0, 1.1):
            sync.update(kind, stamp, f'{kind[0]}{stamp}')
    assert fired == [(1.1, 'o1.1', 'j1.1')]


def test_a_stamp_passed_by_a_later_one_is_dropped_and_counted():
    sync, fired = _sync(history=10)
    sync.update('odom', 1.0, 'o1')
    sync.update('odom', 1.1, 'o2')
    sync.update('joints', 1.1, 'j2')       # the partner of 1.0 never came
    sync.update('joints', 1.0, 'j1')       # too late: 1.1 fired
    assert fired == [(1.1, 'o2', 'j2')] and sync.passed == 1


def test_a_refused_set_is_not_consumed_and_fires_again():
    answers = [False, None]
    fired = []

    def fire(stamp, values):
        fired.append(stamp)
        return answers.pop(0)
    sync = StampSync('odom', ['joints'], fire, history=4)
    sync.update('joints', 2.0, 'j')
    sync.update('odom', 2.0, 'o')
    assert fired == [2.0] and sync.last_fired < 2.0
    sync.update('odom', 2.0, 'o')          # the state re-published
    assert fired == [2.0, 2.0] and sync.last_fired == 2.0


def test_with_a_tolerance_the_newest_values_are_paired_as_without_a_history():
    # joint_states with a gap: odom 0.1 has no joint within 0 s; with 0.05 s tolerance the
    # newest pairing fires 0.0 and 0.12 and never pairs 0.1 with the joint of 0.12.
    for history in (1, 10):
        sync, fired = _sync(tolerance=0.05, history=history)
        sync.update('joints', 0.0, 'j0')
        sync.update('odom', 0.0, 'o0')
        sync.update('odom', 0.1, 'o1')
        sync.update('odom', 0.12, 'o2')
        sync.update('joints', 0.12, 'j2')
        assert fired == [(0.0, 'o0', 'j0'), (0.12, 'o2', 'j2')], history


def test_a_repeat_is_the_lockstep_state_again_and_anything_else_of_its_stamp_is_dropped():
    repeats, conflicts = [], []
    for tolerance in (0.0, 0.05):
        fired = []
        sync = StampSync('odom', ['joints'], lambda stamp, values: fired.append(values['odom']),
                         tolerance=tolerance, repeat=repeats.append, conflict=conflicts.append)
        sync.update('joints', 1.0, 'j')
        sync.update('odom', 1.0, ('o', np.array([1.0, 2.0])))
        # The same state again: in lockstep the simulator re-publishing it (answered again);
        # in real time no one re-publishes a state, so it is a second source.
        sync.update('odom', 1.0, ('o', np.array([1.0, 2.0])))
        # Another value of the answered stamp: a second source, in either mode.
        sync.update('odom', 1.0, ('o', np.array([1.0, 2.5])))
        assert len(fired) == 1 and sync.latest['odom'][1][1][1] == 2.0  # the answered state
        sync.update('joints', 1.1, 'j')
        sync.update('odom', 1.1, ('o', np.array([1.0, 3.0])))
        assert len(fired) == 2
    assert repeats == [1.0] and conflicts == [1.0, 1.0, 1.0]


def test_an_exact_partner_pairs_by_the_very_stamp_whatever_the_tolerance():
    # tracking_error of 1.02 s comes before its tracking_reference: within the 0.05 s tolerance
    # the reference of 1.00 s would pair with it; as an exact partner it waits for its own.
    fired = []
    sync = StampSync('error', ['reference', 'odom'], lambda stamp, values: fired.append(
        (stamp, values['reference'])), tolerance=0.05, exact=('reference',))
    sync.update('odom', 1.0, 'o')
    sync.update('reference', 1.0, 'r1.00')
    sync.update('error', 1.0, 'e1.00')
    sync.update('odom', 1.02, 'o')
    sync.update('error', 1.02, 'e1.02')
    assert fired == [(1.0, 'r1.00')]
    sync.update('reference', 1.02, 'r1.02')
    assert fired == [(1.0, 'r1.00'), (1.02, 'r1.02')]


def test_stamp_pairs_give_the_newest_stamp_every_input_came_for():
    pairs = StampPairs(('error', 'reference'), history=3)
    assert pairs.newest() is None
    pairs.update('error', 1.0, 'e1')
    pairs.update('reference', 1.0, 'r1')
    pairs.update('error', 1.2, 'e2')  # its reference is still on the way
    assert pairs.newest() == (1.0, {'error': 'e1', 'reference': 'r1'})
    pairs.update('reference', 1.2, 'r2')
    assert pairs.newest() == (1.2, {'error': 'e2', 'reference': 'r2'})
    for stamp in (1.4, 1.6, 1.8):
        pairs.update('error', stamp, 'e')
    assert pairs.newest() is None  # 1.2 left the error's history of three
    pairs.reset()
    assert pairs.newest() is None


def test_with_nearest_a_primary_later_than_the_tolerance_pairs_the_partner_of_its_stamp():
    # Real time, a chain lagging 0.1 s: the newest partner is 0.1 s newer than the primary.
    for nearest, expected in ((8, [(1.0, 'o1.0', 'j1.0')]), (1, [])):
        sync, fired = _sync(tolerance=0.05, nearest=nearest)
        for k in range(6):
            stamp = round(1.0 + 0.02 * k, 9)
            sync.update('joints', stamp, f'j{stamp}')
        sync.update('odom', 1.0, 'o1.0')
        assert fired == expected, nearest
    # Nothing within the tolerance: not fired.
    sync, fired = _sync(tolerance=0.05, nearest=8)
    sync.update('joints', 1.2, 'j1.2')
    sync.update('odom', 1.0, 'o1.0')
    assert fired == []
