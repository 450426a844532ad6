"""
Error coordinates of path tracking: displacement, heading and curvature errors (paper §II.C).

The paper translates the planar pose into three errors (Fig. 3, eqs. 15-17): the displacement
error ``e_d`` (the tractor's offset from the path), the heading error ``e_h`` and the curvature
error ``e_c = 1/r - 1/R`` between the circle the vehicle drives and the path's. With the closest
path point ``s*``, its tangent angle ``theta_p``, curvature ``kappa_p`` and left normal ``n``:

- ``e_d = (p_f - p(s*)) . n`` [m], left of the path positive (REP-103);
- ``e_h = wrap(theta_f - theta_p)`` [rad] in the ``paper`` definition, or the course error
  ``wrap(theta_f + beta_hat - theta_p)`` in the ``slip_aware`` one (doc/models.md): with front slip
  the front axle moves along ``theta_f + beta``, not along its body heading, so the course is what
  ``e_d`` integrates (``de_d/dt = v sin e_h``);
- ``e_c = kappa_ss(gamma, alpha_hat, beta_hat) - kappa_p`` [1/m] in both, with
  ``kappa_ss = sin(gamma + beta - alpha) / (l_f cos(gamma - alpha) + l_r cos alpha)`` the
  curvature of the steady turn at the current articulation (eq. 14 with ``u = 0`` over ``v``,
  the paper's ``1/r``).

Angles wrap to (-pi, pi]. Everything is ROS-free.
"""

from dataclasses import dataclass
import math

from lhd_smpc.geometry import wrap_angle
from lhd_smpc.path import ProjectionSettings
from lhd_smpc.vehicle import steady_state_curvature, VehicleParams
import numpy as np

DEFINITIONS = ('slip_aware', 'paper')


@dataclass(frozen=True)
class TrackingErrors:
    """
    The error coordinates of one pose against a path.

    :param e_d: displacement error, left positive [m]
    :param e_h: heading error (body or course, by ``definition``), in (-pi, pi] [rad]
    :param e_c: curvature error ``kappa_ss - kappa_p`` [1/m]
    :param s: progress, the arc length of the closest path point [m]
    :param theta_p: path tangent angle at ``s`` [rad]
    :param kappa_p: path curvature at ``s`` [1/m]
    :param kappa_ss: steady-state curvature of the vehicle [1/m]
    :param point: closest path point ``(x, y)`` [m]
    :param distance: distance from the front axle to ``point`` [m]
    :param lost: the vehicle is farther than the projection's ``lost_distance`` from the path
    :param full_search: the whole path was searched for the closest point
    :param definition: ``'paper'`` or ``'slip_aware'``
    """

    e_d: float
    e_h: float
    e_c: float
    s: float
    theta_p: float
    kappa_p: float
    kappa_ss: float
    point: np.ndarray
    distance: float
    lost: bool
    full_search: bool
    definition: str

    def as_array(self):
        """Return ``[e_d, e_h, e_c]``, the state of the error model (eqs. 20-21)."""
        return np.array((self.e_d, self.e_h, self.e_c))


def _check_definition(definition):
    if definition not in DEFINITIONS:
        raise ValueError(f'definition: expected one of {", ".join(DEFINITIONS)}, '
                         f'got {definition!r}')


_NUMBERS = (int, float, np.floating, np.integer)
_INPUT_NAMES = ('x', 'y', 'theta', 'gamma', 'alpha_hat', 'beta_hat')


def _finite_inputs(values):
    """Return the pose and slip ``values`` (in :data:`_INPUT_NAMES` order) as floats."""
    result = []
    for name, value in zip(_INPUT_NAMES, values):
        if type(value) is not float:  # a Python float needs only the finiteness check
            if isinstance(value, bool) or not isinstance(value, _NUMBERS):
                raise ValueError(f'{name}: expected a number, got {value!r}')
            value = float(value)
        if not math.isfinite(value):
            raise ValueError(f'{name}: must be finite, got {value!r}')
        result.append(value)
    return result


def tracking_errors(path, x, y, theta, gamma, params, alpha_hat=0.0, beta_hat=0.0,
                    definition='slip_aware', s_hint=None, settings=None):
    """
    Return the error coordinates of the front axle pose against ``path`` (§II.C).

    :param path: :class:`lhd_smpc.path.ReferencePath`
    :param x: front axle x [m]
    :param y: front axle y [m]
    :param theta: front body heading ``theta_f`` [rad]
    :param gamma: articulation angle [rad]
    :param params: :class:`lhd_smpc.vehicle.VehicleParams` (``l_f``, ``l_r`` for ``kappa_ss``)
    :param alpha_hat: estimated rear slip [rad]
    :param beta_hat: estimated front slip [rad]
    :param definition: ``'slip_aware'`` (course heading error) or ``'paper'`` (body heading)
    :param s_hint: previous progress for the windowed projection, or ``None`` (full search,
        the branch chosen by the course where branches are about as near)
    :param settings: :class:`lhd_smpc.path.ProjectionSettings`
    :return: :class:`TrackingErrors`
    :raises ValueError: a non-finite input or an unknown ``definition``, naming it
    """
    _check_definition(definition)
    x, y, theta, gamma, alpha_hat, beta_hat = _finite_inputs(
        (x, y, theta, gamma, alpha_hat, beta_hat))
    course = theta + (beta_hat if definition == 'slip_aware' else 0.0)
    # ReferencePath.project's fields without building its Projection (x, y are checked); a
    # full search takes, of branches about as near, the one along the vehicle's course.
    s, point, heading, curvature, lateral, distance, lost, full_search = path._project(
        x, y, s_hint, settings, course)
    kappa_ss = float(steady_state_curvature(gamma, alpha_hat, beta_hat, params))
    return TrackingErrors(
        e_d=lateral, e_h=wrap_angle(course - heading), e_c=kappa_ss - curvature, s=s,
        theta_p=heading, kappa_p=curvature, kappa_ss=kappa_ss, point=point, distance=distance,
        lost=lost, full_search=full_search, definition=definition)


class Tracker:
    """
    Error coordinates along a path, keeping the progress between updates.

    The first update searches the whole path and, of branches about as near (a figure eight's
    crossing), takes the one along the vehicle's course; later ones search a window around the
    previous progress (:meth:`lhd_smpc.path.ReferencePath.project`), so the progress stays on
    its branch of a path that crosses itself. Only a full search after the vehicle was lost
    (farther than ``lost_distance``) may pick another branch, again by the course.

    :param path: :class:`lhd_smpc.path.ReferencePath`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams` (default: the paper's)
    :param definition: ``'slip_aware'`` or ``'paper'``
    :param settings: :class:`lhd_smpc.path.ProjectionSettings`
    """

    def __init__(self, path, params=None, definition='slip_aware', settings=None):
        _check_definition(definition)
        self.path = path
        self.params = params if params is not None else VehicleParams()
        self.definition = definition
        self.settings = settings if settings is not None else ProjectionSettings()
        self.progress = None
        self.last = None

    def reset(self, progress=None):
        """Forget the progress (the next update searches the whole path), or set it [m]."""
        self.progress = None if progress is None else self.path.wrap(progress)
        self.last = None

    def update(self, x, y, theta, gamma, alpha_hat=0.0, beta_hat=0.0):
        """
        Return the :class:`TrackingErrors` of a new pose and remember its progress.

        :raises ValueError: a non-finite input (the progress is kept)
        """
        errors = tracking_errors(self.path, x, y, theta, gamma, self.params, alpha_hat,
                                 beta_hat, self.definition, s_hint=self.progress,
                                 settings=self.settings)
        self.progress = errors.s
        self.last = errors
        return errors

    def preview(self, speed, period, horizon):
        """
        Return the reference preview from the current progress (see ``ReferencePath.preview``).

        :param speed: speed along the path [m/s]
        :param period: control period ``T_s`` [s]
        :param horizon: ``N_p``
        :return: ``(s_k, xy, heading, curvature)`` for ``k = 0..N_p`` at ``s + speed T_s k``
        :raises ValueError: no update yet
        """
        if self.progress is None:
            raise ValueError('progress: no pose yet, call update() first')
        return self.path.preview(self.progress, float(speed) * float(period), horizon)
