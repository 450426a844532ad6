"""
Trace a node process for the latency benchmark, and the bare one-hop reference (ping-pong).

``python -m lhd_smpc.tools.benchmarks.tracing <file> <module> [arguments]`` runs ``module`` (a
node, ``lhd_smpc.nodes.slip_estimator``) as ``__main__`` with every subscription callback and
every ``publish`` of the process timed: for a message with a header, its topic, its stamp and
the wall clock (ns) of the callback's entry, or of the call to ``publish`` (not the DDS
reception: the EventsExecutor of Jazzy cannot hand a callback its message info). The node's code
is not changed; the records go to ``file`` (JSON) when the process ends. :func:`node_stages`
turns the records of a chain of nodes into the time of each node from its input's publication to
its output's: the hop (the call to ``publish`` of the input to its callback in the node:
serialisation, DDS, the executor's wake-up) and the compute (the callback to the call to
``publish`` of the output).

``python -m lhd_smpc.tools.benchmarks.tracing pong`` echoes ``ping`` on ``pong``
(geometry_msgs/Vector3Stamped, the same QoS as ``tracking_error``) with the node executor
(``LHD_SMPC_EXECUTOR``): :func:`ping_pong` times the bare rclpy hop between two processes on
this machine, the floor of one stage of the chain.
"""

import atexit
import json
import runpy
import sys
import time

from geometry_msgs.msg import Vector3Stamped
from lhd_smpc.nodes.qos import LATEST_QOS
from lhd_smpc.nodes.runner import run_node
import numpy as np
from rclpy.node import Node
from rclpy.publisher import Publisher


def _stamp(msg):
    """Return the header stamp of ``msg`` [ns], or ``None`` for a message without a header."""
    header = getattr(msg, 'header', None)
    return None if header is None else header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def install(path):
    """Time every subscription callback and ``publish`` of this process; write ``path`` at exit."""
    taken, published = [], []
    create_subscription = Node.create_subscription
    publish = Publisher.publish

    def traced_subscription(node, msg_type, topic, callback, *args, **kwargs):
        name = topic.strip('/')

        def traced(msg):  # no message info: the EventsExecutor of Jazzy cannot take it
            taken.append((name, _stamp(msg), time.time_ns()))
            return callback(msg)
        return create_subscription(node, msg_type, topic, traced, *args, **kwargs)

    def traced_publish(publisher, msg):
        published.append((publisher.topic_name.strip('/'), _stamp(msg), time.time_ns()))
        publish(publisher, msg)

    def write():
        with open(path, 'w') as stream:
            json.dump({'taken': taken, 'published': published}, stream)

    Node.create_subscription = traced_subscription
    Publisher.publish = traced_publish
    atexit.register(write)


def load(path):
    """Return the records of a traced process: ``(taken, published)``, empty if none."""
    try:
        with open(path) as stream:
            records = json.load(stream)
    except (OSError, ValueError):
        return [], []
    return records['taken'], records['published']


def node_stages(inputs, output, taken, published, stamps, sources):
    """
    Return the hop and compute [s] of one node for each stamp in ``stamps``.

    The input is the last of ``inputs`` whose callback ran for the stamp before the node
    published ``output`` of it (the one that completed the set); its publication is
    ``sources[(topic, stamp)]`` (the call to ``publish`` in its node, traced too).

    :return: ``{'hop': [...], 'compute': [...]}`` of the stamps traced whole
    """
    out = {}
    for topic, stamp, at in published:
        if topic == output and stamp is not None:
            out.setdefault(stamp, at)
    arrivals = {}
    for topic, stamp, entered in taken:
        if topic in inputs and stamp is not None:
            arrivals.setdefault(stamp, []).append((entered, topic))
    result = {'hop': [], 'compute': []}
    for stamp in stamps:
        if stamp not in out:
            continue
        before = [item for item in arrivals.get(stamp, ()) if item[0] <= out[stamp]]
        if not before:
            continue
        entered, topic = max(before)
        source = sources.get((topic, stamp))
        if source is None:
            continue
        result['hop'].append((entered - source) * 1e-9)
        result['compute'].append((out[stamp] - entered) * 1e-9)
    return result


class Pong(Node):
    """Echo every ``ping`` on ``pong`` at once."""

    def __init__(self, **kwargs):
        super().__init__('latency_pong', **kwargs)
        self._pub = self.create_publisher(Vector3Stamped, 'pong', LATEST_QOS)
        self.create_subscription(Vector3Stamped, 'ping', self._pub.publish, LATEST_QOS)


class Ping(Node):
    """Send a stamped ``ping`` now; time the ``pong`` that comes back."""

    def __init__(self, **kwargs):
        super().__init__('latency_ping', **kwargs)
        self._pub = self.create_publisher(Vector3Stamped, 'ping', LATEST_QOS)
        self.create_subscription(Vector3Stamped, 'pong', self._on_pong, LATEST_QOS)
        self.hops = []    # pong's publication - ping's stamp [s]: one hop and one callback
        self.trips = []   # pong's reception here - ping's stamp [s]: the round trip
        self.measuring = False

    def ping(self):
        """Publish a ping stamped with the wall clock now."""
        msg = Vector3Stamped()
        now = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
        self._pub.publish(msg)

    def _on_pong(self, msg, info):
        if self.measuring:
            stamp = _stamp(msg)
            self.hops.append((info['source_timestamp'] - stamp) * 1e-9)
            self.trips.append((info['received_timestamp'] - stamp) * 1e-9)


def ping_pong(spinner, ping, seconds, rate=50.0, warmup=2.0):
    """Ping at ``rate`` for ``warmup`` then ``seconds`` more, spinning ``spinner``; the ping."""
    period = 1.0 / rate
    for measuring, duration in ((False, warmup), (True, seconds)):
        ping.measuring = measuring
        end = time.monotonic() + duration
        due = time.monotonic()
        while time.monotonic() < end:
            if time.monotonic() >= due:
                ping.ping()
                due = max(due + period, time.monotonic())  # late: no burst to catch up
            spinner.spin_once(timeout_sec=max(0.0, min(period, due - time.monotonic())))
    ping.hops, ping.trips = np.array(ping.hops), np.array(ping.trips)
    return ping


def main():
    """Run ``pong``, or a node module traced (module docstring)."""
    if sys.argv[1:2] == ['pong']:
        run_node(Pong, sys.argv[2:])
        return
    path, module = sys.argv[1:3]
    install(path)
    sys.argv = [module] + sys.argv[3:]
    runpy.run_module(module, run_name='__main__', alter_sys=True)


if __name__ == '__main__':
    main()
