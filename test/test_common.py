"""StampSync and Diagnostics' log throttle without a node; run_node on the default context."""

import os
from pathlib import Path
import subprocess
import sys

from lhd_smpc.nodes import common
from lhd_smpc.nodes.common import Diagnostics, run_node, StampSync
import pytest
import rclpy
from rclpy.node import Node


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


class _Logger:
    """A logger that keeps the warnings."""

    def __init__(self):
        self.warnings = []

    def warn(self, message, **_):
        self.warnings.append(message)


class _Node:
    """What Diagnostics needs of a node, with the log kept."""

    def __init__(self):
        self.logger = _Logger()

    def get_logger(self):
        return self.logger

    def create_publisher(self, *_):
        return None

    def create_timer(self, *_):
        return None

    def get_namespace(self):
        return '/'

    def get_name(self):
        return 'node'


def test_rejections_are_logged_throttled_per_kind(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(common.time, 'monotonic', lambda: clock[0])
    node = _Node()
    diagnostics = Diagnostics(node)
    for _ in range(50):
        diagnostics.reject('gate', 'innovation too large')
    diagnostics.reject('odom', 'non-finite pose.pose.position.x: nan')
    assert node.logger.warnings == ['rejected gate: innovation too large',
                                    'rejected odom: non-finite pose.pose.position.x: nan']
    clock[0] += common.REJECT_LOG_PERIOD
    diagnostics.reject('gate', 'innovation too large')
    assert node.logger.warnings[-1] == \
        'rejected gate: innovation too large (49 more gate rejected since the last such log)'
    assert diagnostics.rejected == {'gate': 51, 'odom': 1}


class _Ticking(Node):
    """A node whose first timer tick raises, after shutting rclpy down when ``shutdown``."""

    def __init__(self, shutdown, **kwargs):
        super().__init__('ticking', **kwargs)
        self._shutdown = shutdown
        self.create_timer(0.01, self._tick)

    def _tick(self):
        if self._shutdown:
            rclpy.shutdown()  # what the SIGINT handler does first
        raise RuntimeError("Unable to convert call argument '0' to Python object")


def test_run_node_takes_the_runtime_error_of_an_interrupted_take_as_a_clean_exit():
    run_node(_Ticking, args=[], shutdown=True)
    assert not rclpy.ok()


def test_run_node_raises_any_other_runtime_error_and_still_shuts_down():
    with pytest.raises(RuntimeError, match='convert'):
        run_node(_Ticking, args=[], shutdown=False)
    assert not rclpy.ok()


# A node whose timer callback is interrupted by a real SIGINT and turns the KeyboardInterrupt
# into pybind11's RuntimeError, as an interrupted take does; run by run_node in a process.
_INTERRUPTED_TAKE = """
import os, signal, threading, time
from lhd_smpc.nodes.common import run_node
from rclpy.node import Node


class Taking(Node):
    def __init__(self):
        super().__init__('taking')
        self.create_timer(0.01, self.take)
        threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT)).start()

    def take(self):
        try:
            start = time.monotonic()
            while time.monotonic() - start < 5.0:
                pass
        except KeyboardInterrupt:
            raise RuntimeError("Unable to convert call argument '0' to Python object") from None


run_node(Taking, args=[])
print('clean exit')
"""


def test_a_sigint_inside_rclpy_exits_cleanly_even_before_rclpy_has_shut_down(spawn):
    # Four at once on two cores: the signal thread shuts the context down late (before the
    # grace period, about half of such runs raised).
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    processes = [spawn([sys.executable, '-c', _INTERRUPTED_TAKE], env=env,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for _ in range(4)]
    for process in processes:
        output, _ = process.communicate(timeout=60)
        assert process.returncode == 0 and 'clean exit' in output, output
