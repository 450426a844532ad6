"""
The QoS profiles of the package's topics (the topic graph of doc/architecture.md).

Odometry and joint states are reliable by default; a vehicle driver that publishes with the
sensor-data profile is matched with rclpy's QoS overrides (``QoSOverridingOptions``), e.g.
``qos_overrides./odom.subscription.reliability: best_effort`` (``/odom`` is the resolved topic
name, with the node's namespace).
"""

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
