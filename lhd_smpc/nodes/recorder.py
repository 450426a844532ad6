"""
In-process recorder for the report: every topic raw (for the MCAP bag) and decoded (for metrics).

Not one of the five executables: the report creates it beside them in the same process.
"""

import time

from rclpy.event_handler import SubscriptionEventCallbacks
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
    ``(wall_time, message)`` pairs decoded for the metrics. The callbacks only keep the bytes:
    the decoding waits until :attr:`messages` is read, so that it does not slow the loop being
    recorded.
    """

    def __init__(self, topics, latched=(), decode=None, **kwargs):
        super().__init__('report_recorder', **kwargs)
        self.topic_types = {name: type_name(msg_type) for name, msg_type in topics.items()}
        self.records = []
        self._messages = {name: [] for name in topics}
        self._pending = {name: [] for name in topics}
        self._types = dict(topics)
        decode = set(topics if decode is None else decode)
        for name, msg_type in topics.items():
            qos = LATCHED_RECORD_QOS if name in latched else RECORD_QOS
            # One QoS event handler (incompatible QoS: nothing would be recorded) instead of
            # rclpy's two: the executor polls every handler on each wait, and the recorder must
            # cost the loop it records as little as it can.
            self.create_subscription(
                msg_type, name, self._callback(name, decode), qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(
                    incompatible_qos=self._incompatible(name), use_default_callbacks=False))

    @property
    def messages(self):
        """Return ``{topic: [(wall_time, message), ...]}`` of the decoded topics, up to now."""
        for name, pending in self._pending.items():
            if pending:
                msg_type = self._types[name]
                self._messages[name].extend(
                    (wall, deserialize_message(data, msg_type)) for wall, data in pending)
                pending.clear()
        return self._messages

    def _incompatible(self, name):
        def warn(event):
            self.get_logger().error(f'{name}: a publisher offers an incompatible QoS '
                                    f'({event.last_policy_kind}): it is not recorded')
        return warn

    def _callback(self, name, decode):
        return lambda data: self._on_message(name, name in decode, data)

    def _on_message(self, name, decode, data):
        wall = time.perf_counter()
        data = bytes(data)
        self.records.append((name, self.get_clock().now().nanoseconds, data))
        if decode:
            self._pending[name].append((wall, data))
