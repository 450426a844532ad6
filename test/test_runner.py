"""run_node on the default context: a clean exit after an interrupted take, other errors raised."""

import os
from pathlib import Path
import signal
import subprocess
import sys

from geometry_msgs.msg import TwistWithCovarianceStamped
from lhd_smpc.nodes.runner import run_node
import pytest
import rclpy
from rclpy.node import Node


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
from lhd_smpc.nodes.runner import run_node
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


def test_a_node_process_ended_by_sigint_while_it_answers_its_inputs_prints_no_traceback(
        context, executor, spin_until, spawn):
    # Three slip estimators answering odometry at 500 Hz, each busy in its callback for a good
    # part of the time: a SIGINT landing in one used to leave it publishing on a context that
    # rclpy's signal thread had shut down (a FATAL "publisher's context is invalid" traceback).
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))

    def node(name, *parameters, **kwargs):
        arguments = [item for parameter in parameters for item in ('-p', parameter)]
        return spawn([sys.executable, '-m', f'lhd_smpc.nodes.{name}', '--ros-args', *arguments],
                     cwd=root, env=env, **kwargs)
    node('kinematic_sim', 'mode:=realtime', 'publish_rate:=500.0', stdout=subprocess.DEVNULL,
         stderr=subprocess.DEVNULL)
    estimators = [node('slip_estimator', stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                       text=True) for _ in range(3)]
    estimates = []
    probe = rclpy.create_node('sigint_probe', context=context)
    probe.create_subscription(TwistWithCovarianceStamped, 'slip_estimate', estimates.append, 50)
    executor.add_node(probe)
    try:
        assert spin_until(lambda: len(estimates) >= 600, 60.0), len(estimates)
        for process in estimators:
            os.killpg(process.pid, signal.SIGINT)
        for process in estimators:
            output, _ = process.communicate(timeout=60)
            assert process.returncode == 0, output
            assert 'Traceback' not in output and 'FATAL' not in output, output
    finally:
        executor.remove_node(probe)
        probe.destroy_node()
