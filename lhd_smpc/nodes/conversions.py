"""Message <-> numpy conversions used by several nodes. No model lives here."""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from lhd_smpc.geometry import quaternion_to_yaw, yaw_to_quaternion
from nav_msgs.msg import Path
import numpy as np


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
