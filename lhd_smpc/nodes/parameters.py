"""
Node parameters: declared from :class:`ParamSpec`, validated as a whole, applied when accepted.

A bad value at start refuses to start the node (:class:`ParameterError`); a bad change while it
runs is refused with the reason. :data:`SHARED_PARAMETERS` are the quantities several nodes
share, under one name each; :data:`LIFECYCLE_PARAMETERS` every node's lifecycle parameter.
"""

from dataclasses import dataclass, replace
import math
from typing import Any, Callable, Dict, Iterable, Optional, Sequence

from lhd_smpc.mpc import MpcSettings
from lhd_smpc.settings import DEFAULT_POSE_SOURCE, POSE_SOURCES
from lhd_smpc.vehicle import VehicleParams
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)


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
