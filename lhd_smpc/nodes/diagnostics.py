"""The node's ``/diagnostics``: one status per node, with its rejected inputs counted by kind."""

from collections import Counter
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue


# Rejections of one kind are logged at most once per this many seconds [s].
REJECT_LOG_PERIOD = 5.0
LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR, 'STALE': DiagnosticStatus.STALE}


class Diagnostics:
    """
    One ``DiagnosticStatus`` per node on ``/diagnostics``, published on the node clock.

    Rejections are counted by kind with the last reason kept; the status level and message are
    set by the node; any further key/values are shown as they are.
    """

    def __init__(self, node, period=1.0, hardware_id='lhd'):
        self._node = node
        self._publisher = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.rejected = Counter()
        self.reasons = {}
        self._logged = {}  # kind -> (steady time of its last log, rejections since unlogged)
        self.values = {}
        self.level = 'OK'
        self.message = 'starting'
        self._name = f'{node.get_namespace().rstrip("/")}/{node.get_name()}'.lstrip('/')
        self._hardware_id = hardware_id
        self._timer = node.create_timer(period, self.publish)

    def set_status(self, level, message):
        """Set the status level (``'OK'``, ``'WARN'``, ``'ERROR'``, ``'STALE'``) and message."""
        if level not in LEVELS:
            raise ValueError(f'level: expected one of {", ".join(LEVELS)}, got {level!r}')
        self.level = level
        self.message = message

    def reject(self, kind, reason):
        """
        Count one rejected input of ``kind`` and log the reason, throttled per kind.

        One WARN per kind every :data:`REJECT_LOG_PERIOD` seconds (steady clock), naming how
        many of that kind went unlogged since: a flood of one kind does not hide another.
        """
        self.rejected[kind] += 1
        self.reasons[kind] = reason
        now = time.monotonic()
        last, quiet = self._logged.get(kind, (-math.inf, 0))
        if now - last < REJECT_LOG_PERIOD:
            self._logged[kind] = (last, quiet + 1)
            return
        self._logged[kind] = (now, 0)
        self._node.get_logger().warn(
            f'rejected {kind}: {reason}'
            + (f' ({quiet} more {kind} rejected since the last such log)' if quiet else ''))

    def status(self):
        """Return the current ``DiagnosticStatus``."""
        values = [KeyValue(key=str(key), value=str(value)) for key, value in self.values.items()]
        for kind, count in sorted(self.rejected.items()):
            values.append(KeyValue(key=f'rejected.{kind}', value=str(count)))
            values.append(KeyValue(key=f'rejected.{kind}.last_reason', value=self.reasons[kind]))
        return DiagnosticStatus(level=LEVELS[self.level], name=self._name, message=self.message,
                                hardware_id=self._hardware_id, values=values)

    def publish(self):
        """Publish the current status now."""
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        array.status = [self.status()]
        self._publisher.publish(array)
