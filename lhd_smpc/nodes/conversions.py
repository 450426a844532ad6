"""
Message <-> numpy conversions used by several nodes. No model lives here.

The articulation command is a ``sensor_msgs/JointState`` (:func:`articulation_command`): one
``name`` (the articulation joint), ``velocity`` = [u] (the commanded articulation rate
[rad/s]), ``position`` and ``effort`` empty, and ``header.stamp`` = the stamp of the state it
answers. Why this message: it is the standard stamped joint message (common_interfaces, as
``joint_states``, so the joint is named the same way in the measurement and in the command),
it is what topic-based joint drivers (e.g. ros2_control's topic_based_ros2_control) take as
their command, and its header says which measurement produced the command, which a lockstep
simulator pairs by, a bag shows, and delay compensation needs. A bare ``std_msgs/Float64``
carries none of that; switching_mpc still publishes one for drivers that take a bare rate
(``publish_rate_command``).

The slip estimate is a ``geometry_msgs/TwistWithCovarianceStamped`` (:func:`slip_estimate_msg`):
``twist.linear.x`` = beta_hat (front), ``twist.linear.y`` = alpha_hat (rear) [rad], and the 6 x 6
``covariance`` (row-major over x, y, z, rot x, rot y, rot z) holds the filter's 2 x 2 covariance
of (beta, alpha) in its x-y block [rad^2]; the other four variances are -1 (not estimated) and
their correlations 0. Why this message: common_interfaces has no stamped vector with a
covariance but the ``*WithCovarianceStamped`` geometry types, and of those a twist is where slip
belongs (a slip angle is the direction of an axle's velocity relative to its body, tan beta =
v_lateral / v_longitudinal); the entries are the angles themselves, so the mapping x = beta,
y = alpha of the former ``Vector3Stamped`` is kept.
"""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistWithCovarianceStamped
from lhd_smpc.geometry import quaternion_to_yaw, yaw_to_quaternion
from lhd_smpc.validation import MAX_POSITION, MAX_SLIP_ESTIMATE, MAX_SPEED, plausible
from nav_msgs.msg import Odometry, Path
import numpy as np
from sensor_msgs.msg import JointState

# Variance of a quantity the filtered pose does not estimate (z, roll, pitch, the twist): so
# large that a consumer fusing the odometry by its covariance (robot_localization, say) gives
# it no weight; a -1 (as in the slip estimate) would be a negative variance to such a filter.
UNKNOWN_VARIANCE = 1e6
# Rows of x, y and yaw in the 6 x 6 pose covariance [x, y, z, roll, pitch, yaw] of ROS.
_PLANAR_ROWS = (0, 1, 5)
# Their entries in its 36 row-major values, and a covariance that estimates nothing.
_PLANAR_ENTRIES = np.array([6 * row + column for row in _PLANAR_ROWS for column in _PLANAR_ROWS])
_UNKNOWN_COVARIANCE = np.diag(np.full(6, UNKNOWN_VARIANCE)).reshape(-1)


def stamp_to_seconds(stamp):
    """``builtin_interfaces/Time`` -> seconds as a float."""
    return stamp.sec + 1e-9 * stamp.nanosec


def seconds_to_stamp(seconds):
    """Seconds -> ``builtin_interfaces/Time`` (rounded to the nanosecond)."""
    return nanoseconds_to_stamp(int(round(seconds * 1e9)))


def nanoseconds_to_stamp(nanoseconds):
    """Integer nanoseconds -> ``builtin_interfaces/Time``."""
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


def path_to_msg(xy, yaw, frame_id, stamp, spacing=None):
    """
    Arrays of positions ``(N, 2)`` and headings ``(N,)`` -> ``nav_msgs/Path``.

    :param spacing: time between the poses' stamps [s]: pose ``i`` is stamped ``stamp + i
        spacing`` (a preview at the prediction instants); ``None``: every pose ``stamp``
    """
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    start = stamp.sec * 1_000_000_000 + stamp.nanosec
    step = 0 if spacing is None else int(round(spacing * 1e9))
    positions = np.asarray(xy, dtype=float).reshape(-1, 2).tolist()
    headings = np.asarray(yaw, dtype=float).reshape(-1).tolist()
    poses = []
    # Field by field into the members a new message already holds (a nested constructor
    # argument would build each member twice): a preview goes out every control period.
    for index, ((x, y), heading) in enumerate(zip(positions, headings)):
        pose = PoseStamped()
        header = pose.header
        header.frame_id = frame_id
        nanoseconds = start + index * step
        header.stamp.sec = nanoseconds // 1_000_000_000
        header.stamp.nanosec = nanoseconds % 1_000_000_000
        position = pose.pose.position
        position.x = x
        position.y = y
        _, _, qz, qw = yaw_to_quaternion(heading)
        orientation = pose.pose.orientation
        orientation.z = qz
        orientation.w = qw
        poses.append(pose)
    msg.poses = poses
    return msg


def pose_spacing(msg):
    """Return the stamp differences of successive poses of a ``nav_msgs/Path`` [ns] (int)."""
    stamps = [p.header.stamp.sec * 1_000_000_000 + p.header.stamp.nanosec for p in msg.poses]
    return [later - earlier for earlier, later in zip(stamps, stamps[1:])]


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
    full = _UNKNOWN_COVARIANCE.copy()
    full[_PLANAR_ENTRIES] = np.asarray(covariance, dtype=float).reshape(9)
    return full


def filtered_odometry_msg(pose, stamp, frame_id, child_frame_id):
    """
    :class:`~lhd_smpc.estimation.estimate.FilteredPose` -> ``nav_msgs/Odometry``.

    The message of ``odometry/filtered``.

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
    msg.twist.covariance = _UNKNOWN_COVARIANCE.copy()
    return msg


# Variance of the twist axes a slip estimate does not estimate (module docstring).
NOT_ESTIMATED = -1.0


def slip_estimate_msg(beta, alpha, covariance, stamp, frame_id):
    """
    Return the slip estimate message (module docstring): ``TwistWithCovarianceStamped``.

    :param covariance: 2 x 2 covariance of ``[alpha, beta]`` [rad^2] (the EKF's order), or
        ``None``: not known (every variance -1)
    """
    msg = TwistWithCovarianceStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.twist.twist.linear.x = float(beta)
    msg.twist.twist.linear.y = float(alpha)
    matrix = np.zeros((6, 6))
    np.fill_diagonal(matrix, NOT_ESTIMATED)
    if covariance is not None:
        (aa, ab), (_, bb) = np.asarray(covariance, dtype=float)
        matrix[:2, :2] = ((bb, ab), (ab, aa))
    msg.twist.covariance = matrix.ravel().tolist()
    return msg


def slip_of(msg):
    """
    Slip estimate (``TwistWithCovarianceStamped``) -> ``(beta, alpha)`` [rad].

    Only ``twist.linear.x`` (beta) and ``twist.linear.y`` (alpha) are read.

    :raises ValueError: naming the field, for a non-finite or implausible slip (beyond
        :data:`~lhd_smpc.validation.MAX_SLIP_ESTIMATE`)
    """
    linear = msg.twist.twist.linear
    return (plausible('twist.twist.linear.x (beta)', linear.x, MAX_SLIP_ESTIMATE),
            plausible('twist.twist.linear.y (alpha)', linear.y, MAX_SLIP_ESTIMATE))


def slip_covariance_of(msg):
    """Return the 2 x 2 covariance of ``[alpha, beta]`` [rad^2] of a slip estimate message."""
    block = np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6)[:2, :2]
    return np.array(((block[1, 1], block[0, 1]), (block[1, 0], block[0, 0])))


def articulation_command(u, stamp, joint_name):
    """Return the stamped articulation command (module docstring): a ``JointState``."""
    msg = JointState(name=[joint_name], velocity=[float(u)])
    msg.header.stamp = stamp
    return msg


def command_of(msg, name):
    """
    Articulation command -> ``u`` [rad/s]: the ``velocity`` of the joint ``name``.

    :raises ValueError: as :func:`joint_state_of`, naming the problem
    """
    return joint_state_of(msg, name, velocity=True, position=False)[1]


def joint_state_of(msg, name, velocity=False, position=True):
    """
    Position (and velocity) of the joint ``name`` in a ``sensor_msgs/JointState``.

    As the message defines: ``position``, ``velocity`` and ``effort`` each hold one value per
    ``name`` or are empty. A message that breaks this is refused as a whole (its arrays cannot
    be matched to the names), as is one naming the joint twice.

    :param velocity: the velocity is needed too (it must be there and finite)
    :param position: the position is needed (a command carries the velocity only)
    :return: ``(position, velocity)`` floats; each is ``None`` unless asked for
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
    value = None
    if position:
        if not len(msg.position):
            raise ValueError(f'no position of {name!r} (empty position array)')
        value = float(msg.position[index])
        if not math.isfinite(value):
            raise ValueError(f'non-finite position of {name!r}: {value!r}')
    if not velocity:
        return value, None
    if not len(msg.velocity):
        raise ValueError(f'no velocity of {name!r} (the articulation rate; empty velocity '
                         'array)')
    rate = float(msg.velocity[index])
    if not math.isfinite(rate):
        raise ValueError(f'non-finite velocity of {name!r}: {rate!r}')
    return value, rate
