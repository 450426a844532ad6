"""run_node on the default context: a clean exit after an interrupted take, other errors raised."""

import os
from pathlib import Path
import subprocess
import sys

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
