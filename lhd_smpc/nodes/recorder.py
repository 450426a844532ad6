"""
In-process recorder for the report: every topic raw (for the MCAP bag) and decoded (for metrics).

Not one of the five executables: the report creates it beside them in the same process.
"""

import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

RECORD_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
LATCHED_RECORD_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)


def type_name(msg_type):
    """Return ``'pkg/msg/Type'`` for a generated message class."""
    module = msg_type.__module__.split('.')
    return f'{module[0]}/{module[1]}/{msg_type.__name__}'


class TopicRecorder(Node):
    """
    Subscribe to ``topics`` (``{name: message class}``) and keep what arrives.

    ``records`` holds ``(topic, log_time_ns, cdr_bytes)`` with the log time from the node clock
    (the simulation time when ``use_sim_time`` is set); ``messages[topic]`` holds
    ``(wall_time, message)`` pairs decoded for the metrics.
    """

    def __init__(self, topics, latched=(), decode=None, **kwargs):
        super().__init__('report_recorder', **kwargs)
        self.topic_types = {name: type_name(msg_type) for name, msg_type in topics.items()}
        self.records = []
        self.messages = {name: [] for name in topics}
        decode = set(topics if decode is None else decode)
        for name, msg_type in topics.items():
            qos = LATCHED_RECORD_QOS if name in latched else RECORD_QOS
            self.create_subscription(msg_type, name, self._callback(name, msg_type, decode), qos,
                                     raw=True)

    def _callback(self, name, msg_type, decode):
        return lambda data: self._on_message(name, msg_type, name in decode, data)

    def _on_message(self, name, msg_type, decode, data):
        wall = time.perf_counter()
        self.records.append((name, self.get_clock().now().nanoseconds, bytes(data)))
        if decode:
            self.messages[name].append((wall, deserialize_message(data, msg_type)))
