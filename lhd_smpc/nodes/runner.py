"""
Start and stop a node the Jazzy way: the executor, ``main()``'s spin loop, the package's files.

:func:`run_node` is every node's ``main()``: ``rclpy.init``, spin on the executor
``LHD_SMPC_EXECUTOR`` names, a clean shutdown on Ctrl-C or an external shutdown, and a
:class:`lhd_smpc.nodes.parameters.ParameterError` at start as one line and exit code 2.
"""

import gc
import os
import signal
import sys
import threading
import time

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from lhd_smpc.nodes.parameters import ParameterError
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions

InvalidHandle = _rclpy.InvalidHandle
# 'events': rclpy.experimental.EventsExecutor (C++, the faster); 'single_threaded': rclpy's
# SingleThreadedExecutor, the reference. run_node reads its choice from EXECUTOR_VARIABLE.
EXECUTORS = ('events', 'single_threaded')
DEFAULT_EXECUTOR = 'events'
EXECUTOR_VARIABLE = 'LHD_SMPC_EXECUTOR'


class _Events:
    """
    rclpy's EventsExecutor, and an event of an entity destroyed after it was queued is dropped.

    The EventsExecutor queues an event when it happens; when the node it belongs to is removed
    and destroyed before the event is handled (a node restarted in the same process), handling
    it raises ``InvalidHandle`` ("destruction was requested"). The SingleThreadedExecutor
    never dispatches to a removed node: dropping the event does the same.
    """

    def __init__(self, executor):
        self._executor = executor

    def spin_once(self, timeout_sec=None):
        """Handle one event (wait up to ``timeout_sec``)."""
        try:
            self._executor.spin_once(timeout_sec=timeout_sec)
        except InvalidHandle as error:
            if 'destruction was requested' not in str(error):
                raise

    def __getattr__(self, name):
        return getattr(self._executor, name)


def make_executor(kind, context=None):
    """
    Return a new executor of ``kind`` (one of :data:`EXECUTORS`) on ``context``.

    :raises ValueError: an unknown kind, naming the choices
    """
    if kind == 'events':
        # EventsExecutor enables faulthandler on sys.stderr, which needs a file descriptor:
        # where stderr is replaced by one without (a captured test), it writes to the real one.
        stderr = sys.stderr
        try:
            stderr.fileno()
        except (AttributeError, OSError, ValueError):
            sys.stderr = sys.__stderr__
        try:
            return _Events(EventsExecutor(context=context))
        finally:
            sys.stderr = stderr
    if kind == 'single_threaded':
        return SingleThreadedExecutor(context=context)
    raise ValueError(f'executor: expected one of {", ".join(EXECUTORS)}, got {kind!r}')


class StopSignals:
    """
    SIGINT and SIGTERM ask a spin loop to stop between two callbacks (``with StopSignals()``).

    rclpy's own handler shuts every context down from its signal thread at once: a callback
    running then (a timer publishing, a subscription answering) fails in its next publish with
    "publisher's context is invalid", and the EventsExecutor prints it as a FATAL traceback.
    Here the signal only sets :attr:`requested`; the loop ends after the callback in progress,
    then the node is destroyed and rclpy shut down in order. Use with
    ``rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO)``; outside the main thread
    (where Python cannot handle signals) it installs nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested = False
        self._previous = {}

    def _handle(self, _signum, _frame):
        self.requested = True

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *_):
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}


# rclpy.init without rclpy's signal handlers (StopSignals handles them).
NO_SIGNAL_HANDLERS = SignalHandlerOptions.NO
# How long run_node waits for rclpy's shutdown after a RuntimeError out of spin [s].
SHUTDOWN_GRACE = 1.0
# run_node: longest wait of one spin_once [s] (a shutdown wakes it at once; a signal is seen
# when it returns).
SPIN_PERIOD = 0.1


PACKAGE_NAME = 'lhd_smpc'


def package_share_directory():
    """Return the package's installed share directory, or ``None`` when it is not installed."""
    try:
        return get_package_share_directory(PACKAGE_NAME)
    except (PackageNotFoundError, OSError):  # not in the ament index, or no AMENT_PREFIX_PATH
        return None


def data_directories():
    """
    Return where a relative data file parameter is looked for, in order.

    The current directory (as a shell user expects), then the package's share directory, where
    ``setup.py`` installs ``config/`` (so ``config/lhd_cycle_route.csv`` works under a colcon
    install from anywhere).
    """
    share = package_share_directory()
    return (os.getcwd(),) + ((share,) if share is not None else ())


def run_node(node_class, args=None, executor=None, **kwargs):
    """
    Run one node the Jazzy way: init, spin, clean shutdown on Ctrl-C or external shutdown.

    The node spins on a :func:`make_executor` of ``executor``; by default the environment
    variable ``LHD_SMPC_EXECUTOR`` (:data:`EXECUTOR_VARIABLE`) names it, else
    :data:`DEFAULT_EXECUTOR`. An unknown name exits with 2 before ``rclpy.init``.

    A :class:`ParameterError` at start is printed as one line and the process exits with 2.
    SIGINT and SIGTERM end the spin loop after the callback in progress (:class:`StopSignals`),
    quietly: no callback is cut off in the middle of its publications. A ``RuntimeError`` out of
    spin after rclpy was shut down within :data:`SHUTDOWN_GRACE` (a shutdown from elsewhere
    under a take: pybind11's "unable to convert a call argument") is a clean exit too; any
    other is raised.
    """
    kind = executor or os.environ.get(EXECUTOR_VARIABLE) or DEFAULT_EXECUTOR
    if kind not in EXECUTORS:
        print(f'[{node_class.__name__}] refusing to start: {EXECUTOR_VARIABLE}: expected one '
              f'of {", ".join(EXECUTORS)}, got {kind!r}', file=sys.stderr)
        sys.exit(2)
    rclpy.init(args=args, signal_handler_options=NO_SIGNAL_HANDLERS)
    node = spinner = None
    try:
        with StopSignals() as stop:
            node = node_class(**kwargs)
            spinner = make_executor(kind, node.context)
            spinner.add_node(node)
            # What is alive now lives as long as the process: the cyclic garbage collector no
            # longer scans it (a full collection of the loaded modules pauses 40-150 ms).
            gc.freeze()
            # spin_once, not spin: an exception out of a callback leaves the EventsExecutor's
            # spin logging it and spinning on (a process at 100 % of a core that ignores
            # SIGTERM), while its spin_once raises it here, as the SingleThreadedExecutor does.
            while node.context.ok() and not stop.requested:
                spinner.spin_once(timeout_sec=SPIN_PERIOD)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        deadline = time.monotonic() + SHUTDOWN_GRACE
        while rclpy.ok() and time.monotonic() < deadline:
            time.sleep(0.005)
        if rclpy.ok():
            raise
    except ParameterError as error:
        print(f'[{node_class.__name__}] refusing to start: {error}', file=sys.stderr)
        sys.exit(2)
    finally:
        if spinner is not None:
            spinner.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
