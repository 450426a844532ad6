"""
What the slip EKF answers: the estimate of one step and the filtered pose it carries.

:class:`SlipEstimate` is the answer to one measurement; :func:`filtered_pose` and
:func:`gated_pose` turn it into the pose that ``odometry/filtered`` and ``odometry/gated``
publish (a fix the gate rejects moves neither).
"""

from dataclasses import dataclass, field
import math
from typing import Dict, Optional, Tuple

from lhd_smpc.estimation.process import ALPHA, BETA, GAMMA, PLANAR, THETA, X, Y
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.vehicle import yaw_rate
import numpy as np


@dataclass(frozen=True)
class SlipEstimate:
    """
    The filter's answer to one measurement.

    :param stamp: time of the estimate (the measurement's stamp) [s]
    :param alpha: rear slip estimate [rad]
    :param beta: front slip estimate [rad]
    :param covariance: 2 x 2 covariance of ``[alpha, beta]`` [rad²]
    :param state: the full state ``[x_f, y_f, theta_f, gamma, alpha, beta]``
    :param state_covariance: its 6 x 6 covariance ``P``
    :param accepted: this measurement was fused
    :param frozen: the slip states were frozen (speed below ``min_speed``)
    :param reason: why this measurement was not fused (``''`` if it was)
    :param nis: normalised innovation squared of this measurement (``nan`` if none)
    :param rejected: rejections so far by kind (``non_finite``, ``out_of_order``, ``gate``)
    :param reinitialised: pose re-initialisations so far (gap or gate timeout)
    :param reacquired: returns to the track from before a gate-timeout re-initialisation so
        far (``EkfSettings.gate_timeout``)
    :param change_probability: posterior probability that the slip stepped again (a new change
        hypothesis, started within the last ``change_window``) [-]
    :param changes: slip steps taken over so far
    :param jump: ``(dx, dy)`` [m] when the gate rejected the fix but it fits the prediction
        less this jump of the localisation, measured at the first fix the gate rejected (a
        glitch shifts the fixes it spans by one offset; their motion is still the vehicle's),
        else ``None``
    """

    stamp: float
    alpha: float
    beta: float
    covariance: np.ndarray
    state: np.ndarray
    state_covariance: np.ndarray
    accepted: bool
    frozen: bool
    reason: str = ''
    nis: float = math.nan
    rejected: Dict[str, int] = field(default_factory=dict)
    reinitialised: int = 0
    reacquired: int = 0
    change_probability: float = 0.0
    changes: int = 0
    jump: Optional[Tuple[float, float]] = None

    @property
    def std(self):
        """Return the standard deviations ``(sigma_alpha, sigma_beta)`` [rad]."""
        return tuple(float(s) for s in np.sqrt(np.maximum(np.diag(self.covariance), 0.0)))


@dataclass(frozen=True)
class FilteredPose:
    """
    The filtered pose of the front body at one measurement (what ``odometry/filtered`` carries).

    :param stamp: the measurement's stamp [s]
    :param x: front axle position ``x_f`` [m]
    :param y: front axle position ``y_f`` [m]
    :param yaw: front body heading ``theta_f`` in (-pi, pi] [rad]
    :param covariance: 3 x 3 covariance of ``[x_f, y_f, theta_f]`` [m², m rad, rad²]
    :param speed: the wheel speed as measured (signed) [m/s]
    :param yaw_rate: ``dtheta_f/dt`` of eq. 14 at the estimated state and the measured
        articulation rate [rad/s]
    :param accepted: the measurement was fused (else the pose is the model's prediction)
    """

    stamp: float
    x: float
    y: float
    yaw: float
    covariance: np.ndarray
    speed: float
    yaw_rate: float
    accepted: bool


def filtered_pose(estimate, speed, gamma_rate, params):
    """
    Return the :class:`FilteredPose` of a :class:`SlipEstimate`.

    The pose and its covariance are the ``[x_f, y_f, theta_f]`` block of the estimate's state
    and ``P``: a measurement the gate rejected does not move them (the prediction through it
    does). The yaw rate is eq. 14 (:func:`lhd_smpc.vehicle.yaw_rate`) at the estimated
    articulation and slip with the measured ``speed`` and ``gamma_rate``.

    :param estimate: the filter's answer to one measurement
    :param speed: the wheel speed given with the measurement [m/s]
    :param gamma_rate: the articulation rate given with it [rad/s]
    :param params: :class:`~lhd_smpc.vehicle.VehicleParams` of the filter
    """
    state = estimate.state
    covariance = estimate.state_covariance[np.ix_(PLANAR, PLANAR)]
    rate = yaw_rate(float(state[GAMMA]), float(speed), float(gamma_rate), float(state[ALPHA]),
                    float(state[BETA]), params)
    return FilteredPose(stamp=estimate.stamp, x=float(state[X]), y=float(state[Y]),
                        yaw=float(state[THETA]), covariance=0.5 * (covariance + covariance.T),
                        speed=float(speed), yaw_rate=float(rate), accepted=estimate.accepted)


def gated_pose(estimate, z, speed, gamma_rate, params, settings):
    """
    Return the measured pose where the filter fused ``z``, else the filtered one.

    The fix itself, with its covariance ``R`` (``settings.measurement_covariance``), when the
    gate took it; the fix less the jump when it is a glitch's (``estimate.jump``), so that a
    slip step under the glitch still shows; the model's prediction (:func:`filtered_pose`) when
    the gate rejected it otherwise. A glitch moves nothing, as in the filtered pose, but a good
    fix passes unsmoothed and without the filter's lag: with one fix per control period there
    is little noise to smooth and the lag after a slip step costs more
    (doc/nodes/tracking_error.md).

    :param z: the measurement ``[x_f, y_f, theta_f, gamma]`` given with the estimate
    """
    pose = filtered_pose(estimate, speed, gamma_rate, params)
    if estimate.accepted:
        dx = dy = 0.0
    elif estimate.jump is not None:
        dx, dy = estimate.jump
    else:
        return pose
    covariance = settings.measurement_covariance[np.ix_(PLANAR, PLANAR)]
    return FilteredPose(stamp=pose.stamp, x=float(z[X]) - dx, y=float(z[Y]) - dy,
                        yaw=wrap_angle(float(z[THETA])), covariance=covariance,
                        speed=pose.speed, yaw_rate=pose.yaw_rate, accepted=True)
