"""
Plumbing shared by every lhd_smpc node: lifecycle, parameters, diagnostics, QoS, sync, main().

Nothing here computes a model: it declares and validates parameters, counts rejected input,
publishes ``/diagnostics``, manages the node's lifecycle, and starts and stops a node the Jazzy
way.

Every node is a managed node (:class:`ManagedNode`, an ``rclpy.lifecycle`` node): its
parameters are declared and validated when it is created (a bad value refuses to start), its
publishers are lifecycle publishers, and its subscriptions and working timers exist only while
it is active. ``autostart`` (default true) configures and activates it at once, so ``ros2 run``
just works; a lifecycle manager (``bringup``, ``ros2 lifecycle set``, Nav2's
lifecycle_manager) starts it with ``autostart: false`` and drives the transitions through the
standard ``~/change_state`` and ``~/get_state`` services. ``/diagnostics`` is published in every
state (the status says ``inactive``).

QoS: odometry and joint states are reliable by default; a vehicle driver that publishes with the
sensor-data profile is matched with rclpy's QoS overrides (``QoSOverridingOptions``), e.g.
``qos_overrides./odom.subscription.reliability: best_effort`` (``/odom`` is the resolved topic
name, with the node's namespace).
"""

from collections import Counter
from dataclasses import dataclass, replace
import math
import os
import sys
import time
from typing import Any, Callable, Dict, Iterable, Optional, Sequence

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lhd_smpc.mpc import MpcSettings
from lhd_smpc.settings import DEFAULT_POSE_SOURCE, POSE_SOURCES
from lhd_smpc.vehicle import VehicleParams
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rclpy.qos_overriding_options import QoSOverridingOptions

# reference_path: late joiners (RViz, a restarted tracking_error) get the last path.
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Commands, estimates, errors: the newest value is the only one that matters.
LATEST_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# odom and joint_states: reliable by default (the lockstep loop must not lose a step);
# 'best_effort' matches vehicle drivers that publish with the sensor-data profile.
SENSOR_DEPTH = 5
RELIABLE_SENSOR_QOS = QoSProfile(depth=SENSOR_DEPTH, history=HistoryPolicy.KEEP_LAST,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.VOLATILE)
SENSOR_QOS_CHOICES = ('reliable', 'best_effort')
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


# The QoS overrides the nodes accept for odometry and joint states (history, depth, reliability).
SENSOR_QOS_OVERRIDES = QoSOverridingOptions.with_default_policies


def sensor_qos(kind='reliable', depth=None):
    """
    Return a new QoS profile for odometry and joint states: ``reliable`` or ``best_effort``.

    A new object each call: rclpy's QoS overrides change the profile they are given.

    :param depth: history depth instead of the profile's (``None``: keep it)
    """
    if kind == 'best_effort':
        profile = qos_profile_sensor_data
    elif kind == 'reliable':
        profile = RELIABLE_SENSOR_QOS
    else:
        raise ValueError(f'sensor_qos: expected one of {SENSOR_QOS_CHOICES}, got {kind!r}')
    return QoSProfile(depth=profile.depth if depth is None else int(depth),
                      history=HistoryPolicy.KEEP_LAST, reliability=profile.reliability,
                      durability=profile.durability)


class ParameterError(ValueError):
    """A parameter given to a node is missing, of the wrong type, out of range or inconsistent."""


@dataclass(frozen=True)
class ParamSpec:
    """
    One node parameter: its default (which fixes its type), documentation and limits.

    :param name: parameter name
    :param default: default value; its type is the parameter's type (write doubles as ``1.0``)
    :param description: what it does
    :param unit: SI unit, or ``''``
    :param low: inclusive lower bound for numbers (``None``: none)
    :param high: inclusive upper bound for numbers (``None``: none)
    :param read_only: it cannot change while the node runs
    :param choices: the allowed values of a string parameter
    """

    name: str
    default: Any
    description: str
    unit: str = ''
    low: Optional[float] = None
    high: Optional[float] = None
    read_only: bool = False
    choices: Sequence[str] = ()

    def descriptor(self):
        """Return the ``ParameterDescriptor`` this spec declares."""
        text = self.description + (f' [{self.unit}]' if self.unit else '')
        descriptor = ParameterDescriptor(description=text, read_only=self.read_only)
        if self.choices:
            descriptor.additional_constraints = 'one of: ' + ', '.join(self.choices)
        if self.low is not None or self.high is not None:
            if isinstance(self.default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=-math.inf if self.low is None else float(self.low),
                    to_value=math.inf if self.high is None else float(self.high))]
            elif isinstance(self.default, int) and not isinstance(self.default, bool):
                descriptor.integer_range = [IntegerRange(
                    from_value=-2 ** 63 if self.low is None else int(self.low),
                    to_value=2 ** 63 - 1 if self.high is None else int(self.high), step=1)]
        return descriptor

    def check(self, value):
        """
        Check one value against the bounds and choices; raise ``ParameterError`` if off.

        rclpy checks ranges itself, but not NaN, nor string choices, nor numbers in lists.
        """
        values = value if isinstance(value, (list, tuple)) else [value]
        for item in values:
            if isinstance(item, float) and not math.isfinite(item):
                raise ParameterError(f'{self.name}: must be finite, got {item!r}')
            if isinstance(item, (int, float)) and not isinstance(item, bool):
                if self.low is not None and item < self.low:
                    raise ParameterError(f'{self.name}: must be >= {self.low}, got {item!r}')
                if self.high is not None and item > self.high:
                    raise ParameterError(f'{self.name}: must be <= {self.high}, got {item!r}')
        if self.choices and value not in self.choices:
            raise ParameterError(
                f'{self.name}: expected one of {", ".join(self.choices)}, got {value!r}')


class NodeParameters:
    """
    Declare a node's parameters, validate every change as a whole, apply accepted ones.

    ``validate(values)`` gets the full candidate ``{name: value}`` dict and raises
    ``ValueError`` with a reason to refuse it (an inconsistent combination, say). ``apply(values,
    changed)`` runs after rclpy stored an accepted change (``add_post_set_parameters_callback``).
    At construction the initial values are validated too, and a refusal raises
    :class:`ParameterError`, which :func:`run_node` turns into a clear message and exit code.
    The half-built node is destroyed before that: nobody holds it to destroy it later, and a
    node left alive keeps its DDS participant (and its discovery traffic) until the process
    ends.
    """

    def __init__(self, node, specs: Iterable[ParamSpec],
                 validate: Optional[Callable[[Dict[str, Any]], None]] = None,
                 apply: Optional[Callable[[Dict[str, Any], set], None]] = None):
        self._node = node
        self._specs = {spec.name: spec for spec in specs}
        self._validate = validate
        self._apply = apply
        for spec in self._specs.values():
            try:
                node.declare_parameter(spec.name, spec.default, spec.descriptor())
            except (InvalidParameterTypeException, InvalidParameterValueException,
                    ParameterException) as error:
                # rclpy appends ': <name>' to its message; the name leads ours already.
                reason = str(error).removesuffix(f': {spec.name}').replace('\n', ' ')
                self._refuse(f'{spec.name}: {reason}')
        self.values = {name: node.get_parameter(name).value for name in self._specs}
        try:
            self._check(self.values)
        except ValueError as error:
            self._refuse(f'invalid parameters: {error}'.replace('\n', ' '))
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)

    def __getitem__(self, name):
        return self.values[name]

    def _refuse(self, message):
        self._node.destroy_node()
        raise ParameterError(message) from None

    def _check(self, values):
        for name, value in values.items():
            self._specs[name].check(value)
        if self._validate is not None:
            self._validate(values)

    def _on_set(self, parameters):
        candidate = dict(self.values)
        candidate.update({p.name: p.value for p in parameters if p.name in self._specs})
        try:
            self._check(candidate)
        except ValueError as error:
            reason = str(error)
            self._node.get_logger().warn(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_post_set(self, parameters):
        changed = {p.name for p in parameters if p.name in self._specs}
        if not changed:
            return
        self.values.update({p.name: p.value for p in parameters if p.name in self._specs})
        if self._apply is not None:
            self._apply(dict(self.values), changed)


_VEHICLE = VehicleParams()
_MPC = MpcSettings()
#: pose_source -> the topic the controllers read the vehicle pose from.
POSE_TOPICS = dict(zip(POSE_SOURCES, ('odometry/filtered', 'odometry/gated', 'odom')))
# The quantities several nodes share, one spec each with the core's default: every node reads
# them under these names, and a scenario file writes them once, in its ``/**:`` block.
SHARED_PARAMETERS = {spec.name: spec for spec in (
    ParamSpec('l_f', _VEHICLE.l_f, 'front body length, front axle to hinge', 'm', low=1e-3),
    ParamSpec('l_r', _VEHICLE.l_r, 'rear body length, hinge to rear axle', 'm', low=1e-3),
    ParamSpec('gamma_min', _VEHICLE.gamma_min, 'lower articulation bound', 'rad'),
    ParamSpec('gamma_max', _VEHICLE.gamma_max, 'upper articulation bound', 'rad'),
    ParamSpec('gamma_rate_max', _VEHICLE.gamma_rate_max, 'articulation rate bound |u|',
              'rad/s', low=1e-6),
    ParamSpec('speed', _VEHICLE.speed, 'front speed v (the simulator drives it; the MPC first '
              'builds its QPs for it)', 'm/s', low=-20.0, high=20.0),
    ParamSpec('control_period', _MPC.control_period, 'T_s: the control period (the MPC timer '
              'and discretisation, the preview spacing, one lockstep step)', 's', low=1e-3,
              high=10.0),
    ParamSpec('prediction_horizon', _MPC.prediction_horizon, 'N_p: prediction steps '
              '(tracking_reference has N_p + 1 poses)', low=1, high=200),
    ParamSpec('pose_source', DEFAULT_POSE_SOURCE,
              'the pose the controllers use (tracking_error for the errors, pure pursuit for '
              'its lookahead): filtered: odometry/filtered (slip_estimator: gated, so a '
              'rejected fix moves nothing); gated: odometry/gated (the fix, or the prediction '
              'where the gate rejected it); raw: the pose of odom', choices=tuple(POSE_TOPICS)),
)}


def shared_parameters(*names, read_only=False):
    """Return the :data:`SHARED_PARAMETERS` specs of ``names`` (``read_only`` for this node)."""
    return tuple(replace(SHARED_PARAMETERS[name], read_only=read_only) for name in names)


# Every node's lifecycle parameter.
LIFECYCLE_PARAMETERS = (
    ParamSpec('autostart', True, 'configure and activate at start (ros2 run just works); false: '
              'stay unconfigured until a lifecycle manager (bringup, ros2 lifecycle set) '
              'drives the transitions', read_only=True),
)


class ManagedNode(LifecycleNode):
    """
    A lifecycle node whose subscriptions and working timers exist only while it is active.

    A subclass declares its parameters (with :data:`LIFECYCLE_PARAMETERS`) and creates its
    lifecycle publishers and status timers in ``__init__``, then calls :meth:`start`. It
    implements ``_activate()`` (create its subscriptions and timers with
    :meth:`managed_subscription` and :meth:`managed_timer`, publish what a new subscriber needs)
    and may implement ``_deactivate()`` (a last message while the publishers are still enabled);
    the managed subscriptions and timers are destroyed after it.
    """

    def __init__(self, node_name, **kwargs):
        super().__init__(node_name, **kwargs)
        self.active = False
        self._managed = []  # subscriptions and timers of the active state

    def destroy_node(self):
        """
        Destroy the node and its lifecycle state machine.

        rclpy's ``LifecycleNode`` leaves its state machine, which holds the node's handle, to the
        garbage collector: until a cycle collection the node and its DDS participant stay alive
        (with the participant's threads and discovery traffic), so a process that creates and
        destroys managed nodes would accumulate them.
        """
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()

    def start(self):
        """Configure and activate now when ``autostart`` is set (end of ``__init__``)."""
        if self.get_parameter('autostart').value:
            self.trigger_configure()
            self.trigger_activate()

    def managed_subscription(self, *args, **kwargs):
        """Create a subscription that is destroyed when the node is deactivated."""
        subscription = self.create_subscription(*args, **kwargs)
        self._managed.append(subscription)
        return subscription

    def managed_timer(self, *args, **kwargs):
        """Create a timer that is destroyed when the node is deactivated."""
        timer = self.create_timer(*args, **kwargs)
        self._managed.append(timer)
        return timer

    def destroy_managed_timer(self, timer):
        """Destroy a timer made by :meth:`managed_timer` before the deactivation."""
        if timer in self._managed:
            self._managed.remove(timer)
        self.destroy_timer(timer)

    def _activate(self):
        """Create the subscriptions and timers of the active state."""

    def _deactivate(self):
        """Send what must go out before the publishers are disabled."""

    def on_activate(self, state):
        """Enable the lifecycle publishers, then start the inputs and timers."""
        result = super().on_activate(state)
        if result == TransitionCallbackReturn.SUCCESS:
            self.active = True
            self._activate()
            self.get_logger().info('active')
        return result

    def on_deactivate(self, state):
        """Stop the inputs and timers, then disable the lifecycle publishers."""
        self._stop()
        self.get_logger().info('inactive')
        return super().on_deactivate(state)

    def on_shutdown(self, state):
        """Stop as a deactivation does when shut down from the active state."""
        self._stop()
        return super().on_shutdown(state)

    def _stop(self):
        if not self.active:
            return
        self._deactivate()
        self.active = False
        for entity in self._managed:
            if hasattr(entity, 'cancel'):
                self.destroy_timer(entity)
            else:
                self.destroy_subscription(entity)
        self._managed = []


def parameter_table(specs: Iterable[ParamSpec]):
    """Markdown rows ``| name | default | unit | description |`` for the README."""
    rows = ['| parameter | default | unit | description |', '|---|---|---|---|']
    for spec in specs:
        rows.append(f'| `{spec.name}` | `{spec.default!r}` | {spec.unit or "-"} | '
                    f'{spec.description}{" (read-only)" if spec.read_only else ""} |')
    return '\n'.join(rows)


# Rejections of one kind are logged at most once per this many seconds [s].
REJECT_LOG_PERIOD = 5.0
LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR, 'STALE': DiagnosticStatus.STALE}


class Diagnostics:
    """
    One ``DiagnosticStatus`` per node on ``/diagnostics``, published on the node clock.

    Rejections are counted by kind with the last reason kept; the status level and message are
    set by the node; any further key/values are shown as they are.
    """

    def __init__(self, node, period=1.0, hardware_id='lhd'):
        self._node = node
        self._publisher = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.rejected = Counter()
        self.reasons = {}
        self._logged = {}  # kind -> (steady time of its last log, rejections since unlogged)
        self.values = {}
        self.level = 'OK'
        self.message = 'starting'
        self._name = f'{node.get_namespace().rstrip("/")}/{node.get_name()}'.lstrip('/')
        self._hardware_id = hardware_id
        self._timer = node.create_timer(period, self.publish)

    def set_status(self, level, message):
        """Set the status level (``'OK'``, ``'WARN'``, ``'ERROR'``, ``'STALE'``) and message."""
        if level not in LEVELS:
            raise ValueError(f'level: expected one of {", ".join(LEVELS)}, got {level!r}')
        self.level = level
        self.message = message

    def reject(self, kind, reason):
        """
        Count one rejected input of ``kind`` and log the reason, throttled per kind.

        One WARN per kind every :data:`REJECT_LOG_PERIOD` seconds (steady clock), naming how
        many of that kind went unlogged since: a flood of one kind does not hide another.
        """
        self.rejected[kind] += 1
        self.reasons[kind] = reason
        now = time.monotonic()
        last, quiet = self._logged.get(kind, (-math.inf, 0))
        if now - last < REJECT_LOG_PERIOD:
            self._logged[kind] = (last, quiet + 1)
            return
        self._logged[kind] = (now, 0)
        self._node.get_logger().warn(
            f'rejected {kind}: {reason}'
            + (f' ({quiet} more {kind} rejected since the last such log)' if quiet else ''))

    def status(self):
        """Return the current ``DiagnosticStatus``."""
        values = [KeyValue(key=str(key), value=str(value)) for key, value in self.values.items()]
        for kind, count in sorted(self.rejected.items()):
            values.append(KeyValue(key=f'rejected.{kind}', value=str(count)))
            values.append(KeyValue(key=f'rejected.{kind}.last_reason', value=self.reasons[kind]))
        return DiagnosticStatus(level=LEVELS[self.level], name=self._name, message=self.message,
                                hardware_id=self._hardware_id, values=values)

    def publish(self):
        """Publish the current status now."""
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        array.status = [self.status()]
        self._publisher.publish(array)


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

    ``repeat(stamp)``, if given, runs when the primary comes again with the stamp last fired:
    the lockstep simulator re-publishes a state nobody answered, and a node that answered it
    already sends its answer again (the one downstream may have restarted and missed it).
    """

    def __init__(self, primary, others, fire, tolerance=0.0, history=1, repeat=None):
        self.primary = primary
        self.required = set(others)
        self.tolerance = tolerance
        self.history = int(history)
        self._fire = fire
        self._repeat = repeat
        self.latest = {}
        self._recent = {}  # key -> {stamp: value}, insertion ordered, at most history
        self.last_fired = -math.inf
        self.passed = 0    # primary stamps dropped unfired because a later one fired

    def update(self, key, stamp, value):
        """Store ``value`` of input ``key`` at ``stamp`` [s]; fire if the set is complete."""
        if key == self.primary and stamp == self.last_fired and self._repeat is not None:
            self._repeat(stamp)
        self.latest[key] = (stamp, value)
        if self.history > 1:
            recent = self._recent.setdefault(key, {})
            recent.pop(stamp, None)
            recent[stamp] = value
            if len(recent) > self.history:
                del recent[next(iter(recent))]
        self.try_fire()

    def try_fire(self):
        """Fire if the primary is new and the required inputs agree with it; return whether."""
        if self.history > 1 and self.tolerance == 0.0:
            return self._try_fire_history()
        if self.primary not in self.latest:
            return False
        stamp, _ = self.latest[self.primary]
        if stamp <= self.last_fired:
            return False
        for key in self.required:
            if key not in self.latest or abs(self.latest[key][0] - stamp) > self.tolerance:
                return False
        if self._fire(stamp, {key: value for key, (_, value) in self.latest.items()}) is False:
            return False
        self.last_fired = stamp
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
            fired = True
        return fired

    def reset(self):
        """Forget everything (after a restart of an upstream node, or a reset)."""
        self.latest.clear()
        self._recent.clear()
        self.last_fired = -math.inf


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


# How long run_node waits for rclpy's shutdown after a RuntimeError out of spin [s].
SHUTDOWN_GRACE = 1.0
# run_node: longest wait of one spin_once [s] (a shutdown wakes it at once).
SPIN_PERIOD = 0.5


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
    A Ctrl-C that lands inside rclpy's C++ take surfaces as pybind11's ``RuntimeError`` (unable
    to convert a call argument) instead of ``KeyboardInterrupt``. rclpy's signal handler shuts
    the context down from its own thread a moment after the interrupt: when that happens within
    :data:`SHUTDOWN_GRACE`, the exit is clean too. Any other ``RuntimeError`` is raised.
    """
    kind = executor or os.environ.get(EXECUTOR_VARIABLE) or DEFAULT_EXECUTOR
    if kind not in EXECUTORS:
        print(f'[{node_class.__name__}] refusing to start: {EXECUTOR_VARIABLE}: expected one '
              f'of {", ".join(EXECUTORS)}, got {kind!r}', file=sys.stderr)
        sys.exit(2)
    rclpy.init(args=args)
    node = spinner = None
    try:
        node = node_class(**kwargs)
        spinner = make_executor(kind, node.context)
        spinner.add_node(node)
        # spin_once, not spin: an exception out of a callback leaves the EventsExecutor's spin
        # logging it and spinning on (a process at 100 % of a core that ignores SIGTERM),
        # while its spin_once raises it here, as the SingleThreadedExecutor does.
        while node.context.ok():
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
