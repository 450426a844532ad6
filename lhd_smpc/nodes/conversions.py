"""Message <-> numpy conversions used by several nodes. No model lives here."""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from lhd_smpc.geometry import quaternion_to_yaw, yaw_to_quaternion
from lhd_smpc.validation import MAX_POSITION, MAX_SLIP_ESTIMATE, MAX_SPEED, plausible
from nav_msgs.msg import Odometry, Path
import numpy as np

# Variance of a quantity a planar estimate does not estimate (z, roll, pitch, the twist): so
# large that a consumer fusing the message (robot_localization, say) gives it no weight.
UNKNOWN_VARIANCE = 1e6
# Rows of x, y and yaw in the 6 x 6 pose covariance [x, y, z, roll, pitch, yaw] of ROS.
_PLANAR_ROWS = (0, 1, 5)


def stamp_to_seconds(stamp):
    """``builtin_interfaces/Time`` -> seconds as a float."""
    return stamp.sec + 1e-9 * stamp.nanosec


def seconds_to_stamp(seconds):
    """Seconds -> ``builtin_interfaces/Time`` (rounded to the nanosecond)."""
    nanoseconds = int(round(seconds * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def pose_yaw(pose):
    """Yaw [rad] of a ``geometry_msgs/Pose``; ``ValueError`` if its quaternion is not unit."""
    q = pose.orientation
    return quaternion_to_yaw(q.x, q.y, q.z, q.w)


def fill_pose(pose, x, y, yaw):
    """Write a planar pose into a ``geometry_msgs/Pose`` in place and return it."""
    pose.position.x = float(x)
    pose.position.y = float(y)
    pose.position.z = 0.0
    q = yaw_to_quaternion(yaw)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
    return pose


def path_to_msg(xy, yaw, frame_id, stamp):
    """Arrays of positions ``(N, 2)`` and headings ``(N,)`` -> ``nav_msgs/Path``."""
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    poses = []
    for (x, y), heading in zip(np.asarray(xy, dtype=float), np.asarray(yaw, dtype=float)):
        pose = PoseStamped()
        pose.header = msg.header
        fill_pose(pose.pose, x, y, heading)
        poses.append(pose)
    msg.poses = poses
    return msg


def msg_to_path(msg):
    """
    ``nav_msgs/Path`` -> ``(xy (N, 2), yaw (N,))``.

    :raises ValueError: a non-finite coordinate or a non-unit quaternion, naming the pose index
    """
    count = len(msg.poses)
    xy = np.empty((count, 2))
    yaw = np.empty(count)
    for index, stamped in enumerate(msg.poses):
        position = stamped.pose.position
        if not (math.isfinite(position.x) and math.isfinite(position.y)):
            raise ValueError(f'poses[{index}]: non-finite position')
        xy[index] = position.x, position.y
        try:
            yaw[index] = pose_yaw(stamped.pose)
        except ValueError as error:
            raise ValueError(f'poses[{index}]: {error}') from None
    return xy, yaw


def odometry_planar(msg):
    """
    ``nav_msgs/Odometry`` -> ``(x, y, yaw, speed)``: the fields a planar consumer reads.

    ``speed`` is ``twist.twist.linear.x`` (the wheel speed). Nothing else in the message is
    read, so a non-finite value in an unread field (``position.z``, the covariances, the rest
    of the twist) has no effect.

    :raises ValueError: naming the field, for a non-finite or implausible position (beyond
        :data:`~lhd_smpc.validation.MAX_POSITION`) or speed (beyond
        :data:`~lhd_smpc.validation.MAX_SPEED`), or an orientation that is not a finite unit
        quaternion
    """
    pose = msg.pose.pose
    for name, value, limit in (('pose.pose.position.x', pose.position.x, MAX_POSITION),
                               ('pose.pose.position.y', pose.position.y, MAX_POSITION),
                               ('twist.twist.linear.x', msg.twist.twist.linear.x, MAX_SPEED)):
        plausible(name, value, limit)
    try:
        yaw = pose_yaw(pose)
    except ValueError as error:
        raise ValueError(f'pose.pose.orientation: {error}') from None
    return pose.position.x, pose.position.y, yaw, msg.twist.twist.linear.x


def planar_covariance(covariance):
    """
    3 x 3 covariance of ``[x, y, yaw]`` -> the 36 row-major entries of a ROS pose covariance.

    The ROS layout is ``[x, y, z, roll, pitch, yaw]``; z, roll and pitch, which a planar
    estimate does not have, get :data:`UNKNOWN_VARIANCE` on the diagonal and no correlation.
    """
    full = np.diag(np.full(6, UNKNOWN_VARIANCE))
    full[np.ix_(_PLANAR_ROWS, _PLANAR_ROWS)] = np.asarray(covariance, dtype=float)
    return full.reshape(-1)


def filtered_odometry_msg(pose, stamp, frame_id, child_frame_id):
    """
    :class:`lhd_smpc.ekf.FilteredPose` -> ``nav_msgs/Odometry`` (``odometry/filtered``).

    Pose and its covariance in ``frame_id`` (:func:`planar_covariance`); twist in
    ``child_frame_id``: ``linear.x`` the speed, ``angular.z`` the yaw rate, their covariance
    not estimated (:data:`UNKNOWN_VARIANCE` on the diagonal).
    """
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    fill_pose(msg.pose.pose, pose.x, pose.y, pose.yaw)
    msg.pose.covariance = planar_covariance(pose.covariance)
    msg.twist.twist.linear.x = float(pose.speed)
    msg.twist.twist.angular.z = float(pose.yaw_rate)
    msg.twist.covariance = np.diag(np.full(6, UNKNOWN_VARIANCE)).reshape(-1)
    return msg


def slip_of(msg):
    """
    ``geometry_msgs/Vector3Stamped`` slip estimate -> ``(beta, alpha)`` [rad]: x = beta, y = alpha.

    :raises ValueError: naming the field, for a non-finite or implausible slip (beyond
        :data:`~lhd_smpc.validation.MAX_SLIP_ESTIMATE`)
    """
    return (plausible('vector.x (beta)', msg.vector.x, MAX_SLIP_ESTIMATE),
            plausible('vector.y (alpha)', msg.vector.y, MAX_SLIP_ESTIMATE))


def joint_state_of(msg, name, velocity=False):
    """
    Position (and velocity) of the joint ``name`` in a ``sensor_msgs/JointState``.

    As the message defines: ``position``, ``velocity`` and ``effort`` each hold one value per
    ``name`` or are empty. A message that breaks this is refused as a whole (its arrays cannot
    be matched to the names), as is one naming the joint twice.

    :param velocity: the velocity is needed too (it must be there and finite)
    :return: ``(position, velocity)`` floats; ``velocity`` is ``None`` unless asked for
    :raises ValueError: naming the problem: joint missing or repeated, array lengths that do
        not match ``name``, a missing or non-finite value
    """
    names = list(msg.name)
    if name not in names:
        raise ValueError(f'no {name!r} in name {names}')
    if names.count(name) > 1:
        raise ValueError(f'{name!r} appears {names.count(name)} times in name')
    count = len(names)
    for field, values in (('position', msg.position), ('velocity', msg.velocity),
                          ('effort', msg.effort)):
        if len(values) not in (0, count):
            raise ValueError(f'{count} names but {len(values)} {field} values (each array '
                             'must be empty or hold one value per name)')
    index = names.index(name)
    if not len(msg.position):
        raise ValueError(f'no position of {name!r} (empty position array)')
    position = float(msg.position[index])
    if not math.isfinite(position):
        raise ValueError(f'non-finite position of {name!r}: {position!r}')
    if not velocity:
        return position, None
    if not len(msg.velocity):
        raise ValueError(f'no velocity of {name!r} (the articulation rate; empty velocity '
                         'array)')
    rate = float(msg.velocity[index])
    if not math.isfinite(rate):
        raise ValueError(f'non-finite velocity of {name!r}: {rate!r}')
    return position, rate
