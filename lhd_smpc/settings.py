"""
Core objects from flat parameter dicts: one mapping shared by the nodes and the ROS-free loop.

Each node declares its parameters (``lhd_smpc.nodes.*``) and hands the values, as a flat
``{name: value}`` dict, to a builder here; :mod:`lhd_smpc.scenario` reads the same YAML files
(:func:`load_parameters`) and calls the same builders, so a scenario means one thing with or
without ROS.
"""

from dataclasses import fields
import os

from lhd_smpc.actuator import ActuatorParams
from lhd_smpc.estimation.settings import EkfSettings
from lhd_smpc.localization import LocalizationSettings
from lhd_smpc.mpc import MpcSettings
from lhd_smpc.path import ProjectionSettings
from lhd_smpc.pure_pursuit import PurePursuit, PurePursuitSettings
from lhd_smpc.route_file import load_route_file, route_poses
from lhd_smpc.slip import MeasurementNoise, slip_profile, spec_from_flat
from lhd_smpc.speed import constant_profile, SpeedProfile
from lhd_smpc.switching import SwitchingController, SwitchingSettings
from lhd_smpc.vehicle import VehicleParams
import yaml

_VEHICLE_FIELDS = ('l_f', 'l_r', 'gamma_min', 'gamma_max', 'gamma_rate_max', 'speed')
#: ``pose_source``, the pose both controllers use: the slip EKF's filtered pose (the default),
#: the fix unless the EKF's gate rejected it (``gated``), or the fix itself (``raw``).
POSE_SOURCES = ('filtered', 'gated', 'raw')
DEFAULT_POSE_SOURCE = 'filtered'


def vehicle_params(values):
    """Return the :class:`VehicleParams` of the vehicle keys present in ``values``."""
    return VehicleParams(**{name: float(values[name]) for name in _VEHICLE_FIELDS
                            if name in values})


def actuator_params(values):
    """Return the :class:`ActuatorParams` of ``actuator_time_constant``, ``actuator_delay``."""
    return ActuatorParams(time_constant=float(values.get('actuator_time_constant', 0.0)),
                          delay=float(values.get('actuator_delay', 0.0)))


_LOCALIZATION_FIELDS = ('latency', 'glitch_offset', 'glitch_start', 'glitch_duration',
                        'dropout_probability', 'outlier_probability', 'outlier_size')


def localization_settings(values):
    """Return the simulator's :class:`LocalizationSettings` of its ``localization.*`` values."""
    given = {name: values[f'localization.{name}'] for name in _LOCALIZATION_FIELDS
             if f'localization.{name}' in values}
    if 'glitch_offset' in given:
        given['glitch_offset'] = tuple(given['glitch_offset'])
    return LocalizationSettings(seed=values.get('seed', 0), **given)


def slip_profile_of(values):
    """Return the simulator's slip profile of the ``slip.*`` and ``seed`` values."""
    return slip_profile(spec_from_flat(values, seed=values['seed']))


SPEED_PROFILE_TYPES = ('constant', 'time', 'distance')


def speed_profile_of(values):
    """
    Return the simulator's :class:`lhd_smpc.speed.SpeedProfile` of its parameter values.

    ``speed_profile.type: constant`` (or absent) drives ``speed``; ``time`` or ``distance`` the
    signed ``speed_profile.values`` at ``speed_profile.breaks``.
    """
    kind = values.get('speed_profile.type', 'constant')
    if kind not in SPEED_PROFILE_TYPES:
        raise ValueError(f'speed_profile.type: expected one of {", ".join(SPEED_PROFILE_TYPES)}, '
                         f'got {kind!r}')
    if kind == 'constant':
        return constant_profile(values['speed'])
    return SpeedProfile(kind, tuple(values['speed_profile.breaks']),
                        tuple(values['speed_profile.values']),
                        float(values.get('speed_profile.creep', 0.1)),
                        float(values.get('speed_profile.stand', 0.0)))


def projection_settings(values):
    """Return the tracking_error's :class:`ProjectionSettings` of its parameter values."""
    return ProjectionSettings(**{field.name: float(values[field.name])
                                 for field in fields(ProjectionSettings)})


def measurement_noise(values):
    """Return the simulator's :class:`MeasurementNoise` of the ``noise.*`` and ``seed`` values."""
    return MeasurementNoise(position_std=values['noise.position_std'],
                            heading_std=values['noise.heading_std'],
                            articulation_std=values['noise.articulation_std'],
                            seed=values['seed'])


_SHAPE_KEYS = {
    'circle': ('center', 'radius', 'direction', 'start_angle'),
    'line': ('start', 'end'),
    'figure_eight': ('center', 'half_length', 'half_width'),
    's_curve': ('start', 'heading', 'length', 'offset', 'lead'),
    'waypoints': ('waypoints', 'closed'),
    'csv': ('csv_file', 'closed'),
}


def path_spec(values):
    """Return the :func:`lhd_smpc.path.build_path` dict of the ``path.*`` parameter values."""
    kind = values['path.type']
    spec = {'type': kind, 'spacing': values['path.knot_spacing']}
    for key in _SHAPE_KEYS.get(kind, ()):
        value = values[f'path.{key}']
        spec[key] = list(value) if isinstance(value, (list, tuple)) else value
    return spec


# The path_planner parameters that name a data file, by path type.
DATA_FILE_PARAMETERS = {'csv': 'path.csv_file', 'route': 'path.route_file'}


def resolve_file(name, directories, parameter):
    """
    Return the file ``name`` names: as is when absolute, else the first of ``directories`` holds.

    A ROS user gives a data file relative to where the node runs or to the package's share
    directory (where ``setup.py`` installs ``config/``): the caller lists those directories in
    that order (the node looks up the share directory; this module knows no ROS). An empty name
    is returned as it is (the builder refuses it with its own reason).

    :raises ValueError: naming ``parameter`` and every place tried when none holds the file
    """
    name = str(name).strip()
    if not name or os.path.isabs(name):
        return name
    tried = [os.path.join(directory, name) for directory in directories]
    for candidate in tried:
        if os.path.isfile(candidate):
            return candidate
    raise ValueError(f'{parameter}: {name!r} not found; tried '
                     + (', '.join(repr(candidate) for candidate in tried) or 'no directory'))


def resolve_data_files(values, directories):
    """
    Return ``values`` with the data file of its ``path.type`` resolved by :func:`resolve_file`.

    Only the file the path type reads is resolved (a stale ``path.csv_file`` does not refuse a
    route path).
    """
    parameter = DATA_FILE_PARAMETERS.get(values.get('path.type'))
    if parameter is None or parameter not in values:
        return values
    return {**values, parameter: resolve_file(values[parameter], directories, parameter)}


def planner_route(values):
    """
    Return the path_planner's smoothed route (``path.type: route``) of its parameter values.

    :return: :class:`lhd_smpc.route_file.Route`
    :raises ValueError: naming the file, the waypoint or the segment
    """
    name = str(values['path.route_file']).strip()
    if not name:
        raise ValueError('path.route_file: required for a route path')
    return route_poses(*load_route_file(name), vehicle_params(values),
                       float(values['sample_spacing']))


def ekf_settings(values):
    """Return the slip EKF's :class:`EkfSettings`: its fields are the slip_estimator's names."""
    return EkfSettings(**{item.name: values[item.name] for item in fields(EkfSettings)
                          if item.name in values})


def _settings(cls, values):
    """
    Return ``cls`` (a settings dataclass) of the ``values`` its fields name.

    The fields are the node parameters of the same name (one vocabulary), so a refusal names
    the parameter to fix; lists become tuples, fields missing from ``values`` keep the
    dataclass default.
    """
    given = {}
    for item in fields(cls):
        if item.name in values:
            value = values[item.name]
            given[item.name] = tuple(value) if isinstance(value, (list, tuple)) else value
    return cls(**given)


def controllers(values):
    """
    Build the switching_mpc controllers from its parameter values.

    :return: ``(SwitchingController, PurePursuit)``
    :raises ValueError: naming the node parameter of a bad value or combination
    """
    params = vehicle_params(values)
    mpc = _settings(MpcSettings, values)
    switching = _settings(SwitchingSettings, values)
    pursuit = _settings(PurePursuitSettings, values)
    return SwitchingController(mpc, switching, params), PurePursuit(pursuit, params)


def _flatten(tree, prefix=''):
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def load_parameters(*files, nodes=()):
    """
    Read ROS 2 parameter files into ``{node_name: {flat_name: value}}``.

    As ``--params-file`` does: nested keys are joined with dots, a ``/**`` section applies to
    every node, ``/**/name`` to the node ``name`` in any namespace, and where sections set the
    same parameter the later one (in file order, then section order) wins. ``nodes`` names
    nodes to include even if no file names them.
    """
    sections = []
    names = list(nodes)
    for filename in files:
        with open(filename) as stream:
            document = yaml.safe_load(stream) or {}
        for selector, section in document.items():
            # '/**/name' (any namespace) and '/name' select the node 'name'.
            selector = selector.removeprefix('/**/').lstrip('/') if selector != '/**' else \
                selector
            sections.append((selector, _flatten((section or {}).get('ros__parameters', {}))))
            if selector != '/**' and selector not in names:
                names.append(selector)
    result = {}
    for name in names:
        values = {}
        for selector, section in sections:
            if selector in ('/**', name):
                values.update(section)
        result[name] = values
    return result
