"""Diagnostics' log throttle without a node."""

from lhd_smpc.nodes import diagnostics as diagnostics_module
from lhd_smpc.nodes.diagnostics import Diagnostics


class _Logger:
    """A logger that keeps the warnings."""

    def __init__(self):
        self.warnings = []

    def warn(self, message, **_):
        self.warnings.append(message)


class _Node:
    """What Diagnostics needs of a node, with the log kept."""

    def __init__(self):
        self.logger = _Logger()

    def get_logger(self):
        return self.logger

    def create_publisher(self, *_):
        return None

    def create_timer(self, *_):
        return None

    def get_namespace(self):
        return '/'

    def get_name(self):
        return 'node'


def test_rejections_are_logged_throttled_per_kind(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(diagnostics_module.time, 'monotonic', lambda: clock[0])
    node = _Node()
    diagnostics = Diagnostics(node)
    for _ in range(50):
        diagnostics.reject('gate', 'innovation too large')
    diagnostics.reject('odom', 'non-finite pose.pose.position.x: nan')
    assert node.logger.warnings == ['rejected gate: innovation too large',
                                    'rejected odom: non-finite pose.pose.position.x: nan']
    clock[0] += diagnostics_module.REJECT_LOG_PERIOD
    diagnostics.reject('gate', 'innovation too large')
    assert node.logger.warnings[-1] == \
        'rejected gate: innovation too large (49 more gate rejected since the last such log)'
    assert diagnostics.rejected == {'gate': 51, 'odom': 1}
