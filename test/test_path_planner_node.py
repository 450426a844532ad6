"""In-process tests of the path_planner node: latched path, live changes, refusals."""

import math
from pathlib import Path as Path_
import shutil

from ament_index_python.packages import PackageNotFoundError
from lhd_smpc.nodes import runner
from lhd_smpc.nodes.conversions import msg_to_path
from lhd_smpc.nodes.parameters import ParameterError
from lhd_smpc.nodes.path_planner import PathPlanner
from lhd_smpc.nodes.qos import LATCHED_QOS
from nav_msgs.msg import Path
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter


def listen(context, executor, received):
    """Create a late-joining subscriber node collecting reference_path messages."""
    node = Node('path_listener', context=context)
    node.create_subscription(Path, 'reference_path', received.append, LATCHED_QOS)
    executor.add_node(node)
    return node


def test_latched_path_reaches_a_late_subscriber(context, executor, spin_until):
    planner = PathPlanner(context=context)
    executor.add_node(planner)
    received = []
    listener = None
    try:
        assert planner.published == 1  # published at start, before anyone listened
        listener = listen(context, executor, received)
        assert spin_until(lambda: received, 5.0)
        msg = received[0]
        assert msg.header.frame_id == 'odom'
        xy, yaw = msg_to_path(msg)
        # The paper's circle: center (11, -3), radius 10, from the bottom, counter-clockwise.
        np.testing.assert_allclose(np.hypot(xy[:, 0] - 11.0, xy[:, 1] + 3.0), 10.0, atol=1e-9)
        np.testing.assert_allclose(xy[0], [11.0, -13.0], atol=1e-9)
        np.testing.assert_allclose(xy[-1], xy[0])  # closed: the last pose repeats the first
        assert yaw[0] == pytest.approx(0.0, abs=1e-9)
        assert len(xy) == math.ceil(2 * math.pi * 10.0 / 0.1) + 1
    finally:
        for node in (planner, listener):
            if node is not None:
                executor.remove_node(node)
                node.destroy_node()


def test_parameter_change_republishes_and_bad_change_keeps_the_path(context, executor,
                                                                    spin_until):
    planner = PathPlanner(context=context, parameter_overrides=[
        Parameter('path.type', value='line'), Parameter('path.start', value=[0.0, 0.0]),
        Parameter('path.end', value=[10.0, 0.0]), Parameter('sample_spacing', value=0.5)])
    executor.add_node(planner)
    received = []
    listeners = []
    try:
        listeners.append(listen(context, executor, received))
        assert spin_until(lambda: received, 5.0)
        assert len(received[0].poses) == 21
        result = planner.set_parameters([Parameter('path.end', value=[0.0, 8.0])])[0]
        assert result.successful
        assert spin_until(lambda: len(received) == 2, 5.0)
        xy, yaw = msg_to_path(received[1])
        np.testing.assert_allclose(xy[-1], [0.0, 8.0], atol=1e-12)
        np.testing.assert_allclose(yaw, math.pi / 2, atol=1e-12)
        # Refused: a waypoint path with a single distinct point, and a bad sample spacing.
        refused = planner.set_parameters_atomically([
            Parameter('path.type', value='waypoints'),
            Parameter('path.waypoints', value=[1.0, 1.0, 1.0, 1.0])])
        assert not refused.successful
        assert 'waypoints' in refused.reason and 'distinct' in refused.reason
        assert planner.get_parameter('path.type').value == 'line'
        assert planner.diagnostics.rejected['parameters'] == 1
        refused = planner.set_parameters([Parameter('sample_spacing', value=-1.0)])[0]
        assert not refused.successful
        # Too coarse: the s-curve rebuilt from poses 12 m apart is 8 cm off.
        refused = planner.set_parameters_atomically([
            Parameter('path.type', value='s_curve'), Parameter('sample_spacing', value=12.0)])
        assert not refused.successful and 'too coarse' in refused.reason
        # Too large: the knots of a 1e12 m circle would not fit in memory.
        refused = planner.set_parameters_atomically([
            Parameter('path.type', value='circle'), Parameter('path.radius', value=1e12)])
        assert not refused.successful and 'knots' in refused.reason
        # Too many poses for a consumer (200 001 on a 20 km line at 0.1 m): named as such.
        refused = planner.set_parameters_atomically([
            Parameter('path.end', value=[19999.99, 0.0]),
            Parameter('path.knot_spacing', value=1.0), Parameter('sample_spacing', value=0.1)])
        assert not refused.successful and '200001 poses' in refused.reason
        refused = planner.set_parameters([Parameter('frame_id', value='  ')])[0]
        assert not refused.successful and 'frame_id' in refused.reason
        assert planner.published == 2
        # A new late subscriber still gets the last good path.
        late = []
        listeners.append(listen(context, executor, late))
        assert spin_until(lambda: late, 5.0)
        np.testing.assert_allclose(msg_to_path(late[0])[0][-1], [0.0, 8.0], atol=1e-12)
    finally:
        for node in [planner] + listeners:
            executor.remove_node(node)
            node.destroy_node()


def test_every_path_type_from_parameters(context, tmp_path):
    csv_file = tmp_path / 'loop.csv'
    csv_file.write_text('x,y\n0.0,0.0\n10.0,0.0\n10.0,10.0\n0.0,10.0\n')
    cases = {
        'circle': [Parameter('path.radius', value=4.0), Parameter('path.direction', value='cw')],
        'line': [],
        'figure_eight': [Parameter('path.half_length', value=6.0)],
        's_curve': [Parameter('path.offset', value=-2.0)],
        'waypoints': [Parameter('path.waypoints', value=[0.0, 0.0, 5.0, 1.0, 9.0, 4.0])],
        'csv': [Parameter('path.csv_file', value=str(csv_file)),
                Parameter('path.closed', value=True)],
    }
    for kind, extra in cases.items():
        planner = PathPlanner(context=context,
                              parameter_overrides=[Parameter('path.type', value=kind)] + extra)
        try:
            assert planner.published == 1, kind
            assert planner.path.closed == (kind in ('circle', 'figure_eight', 'csv')), kind
            assert planner.diagnostics.level == 'OK'
        finally:
            planner.destroy_node()


def test_bad_parameters_at_start_refuse_to_start(context):
    with pytest.raises(ParameterError, match='radius'):
        PathPlanner(context=context, parameter_overrides=[Parameter('path.radius', value=-2.0)])
    with pytest.raises(ParameterError, match='csv_file'):
        PathPlanner(context=context, parameter_overrides=[
            Parameter('path.type', value='csv'),
            Parameter('path.csv_file', value='/nonexistent/path.csv')])


def test_a_route_file_is_published_in_travel_order_with_the_vehicle_heading(
        context, executor, spin_until, tmp_path):
    route = tmp_path / 'route.csv'
    route.write_text('x, y, direction\n0, 0, forward\n4, 0, forward\n8, 0, reverse\n'
                     '5, 1, reverse\n2, 3, forward\n')
    planner = PathPlanner(context=context, parameter_overrides=[
        Parameter('path.type', value='route'), Parameter('path.route_file', value=str(route))])
    executor.add_node(planner)
    received = []
    listener = listen(context, executor, received)
    try:
        assert spin_until(lambda: received, 5.0)
        xy, yaw = msg_to_path(received[0])
        np.testing.assert_allclose(xy[0], [0.0, 0.0], atol=1e-9)
        np.testing.assert_allclose(xy[-1], [2.0, 3.0], atol=1e-9)
        assert abs(yaw[0]) < 0.05  # forward: along the travel (+x)
        chord = xy[-1] - xy[-2]
        assert chord @ (math.cos(yaw[-1]), math.sin(yaw[-1])) < 0.0, 'reverse: against it'
        values = planner.diagnostics.values
        assert values['cusps'] == 1 and values['segments'].startswith('forward 8.0')
        assert float(values['max_curvature_per_m']) <= float(values['curvature_limit_per_m'])
        # Bad route files: refused with the reason, the last path stays, counted.
        bad = tmp_path / 'bad.csv'
        bad.write_text('0, 0, forward\n1, 0, sideways\n')
        single = tmp_path / 'single.csv'
        single.write_text('0, 0, forward\n')
        for name, reason in ((tmp_path / 'missing.csv', 'cannot read'),
                             (bad, "direction 'sideways' is not forward or reverse"),
                             (single, 'a route needs at least 2')):
            refused = planner.set_parameters([Parameter('path.route_file', value=str(name))])[0]
            assert not refused.successful and reason in refused.reason, refused.reason
            assert reason in planner.diagnostics.reasons['parameters']
        assert planner.diagnostics.rejected['parameters'] == 3
        assert planner.published == 1 and planner.diagnostics.level == 'OK'
        assert planner.get_parameter('path.route_file').value == str(route)
    finally:
        for node in (planner, listener):
            executor.remove_node(node)
            node.destroy_node()


CYCLE_ROUTE = Path_(__file__).resolve().parents[1] / 'config' / 'lhd_cycle_route.csv'


def fake_share(monkeypatch, share):
    """Make the package's share directory lookup answer ``share`` (``None``: not installed)."""
    def lookup(package):
        assert package == 'lhd_smpc'
        if share is None:
            raise PackageNotFoundError(package)
        return str(share)
    monkeypatch.setattr(runner, 'get_package_share_directory', lookup)


def test_a_relative_route_file_is_found_in_the_share_directory_from_elsewhere(
        context, monkeypatch, tmp_path):
    share = tmp_path / 'install' / 'share' / 'lhd_smpc'
    (share / 'config').mkdir(parents=True)
    shutil.copy(CYCLE_ROUTE, share / 'config' / CYCLE_ROUTE.name)
    (share / 'config' / 'loop.csv').write_text('0, 0\n10, 0\n10, 10\n0, 10\n')
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    fake_share(monkeypatch, share)
    planner = PathPlanner(context=context, parameter_overrides=[
        Parameter('path.type', value='route'),
        Parameter('path.route_file', value='config/lhd_cycle_route.csv')])
    try:
        assert planner.published == 1 and planner.diagnostics.level == 'OK'
        assert planner.diagnostics.values['cusps'] == 2  # the LHD cycle: three segments
        # The current directory comes first: a file of the same name there wins.
        (elsewhere / 'config').mkdir()
        (elsewhere / 'config' / 'lhd_cycle_route.csv').write_text(
            '0, 0, forward\n6, 0, forward\n')
        assert planner.set_parameters([Parameter('path.route_file',
                                                 value='./config/lhd_cycle_route.csv')])[0] \
            .successful
        assert planner.diagnostics.values['cusps'] == 0
        assert float(planner.diagnostics.values['length_m']) == pytest.approx(6.0)
        # A csv path resolves the same way.
        assert planner.set_parameters_atomically([
            Parameter('path.csv_file', value='config/loop.csv'),
            Parameter('path.closed', value=True), Parameter('path.type', value='csv')]).successful
        assert planner.path.closed and planner.published == 3
        # A file in neither place: refused naming both places tried, the node keeps its path.
        refused = planner.set_parameters([Parameter('path.csv_file',
                                                    value='config/missing.csv')])[0]
        assert not refused.successful
        for tried in (elsewhere / 'config' / 'missing.csv', share / 'config' / 'missing.csv'):
            assert repr(str(tried)) in refused.reason, refused.reason
        assert refused.reason.startswith("path.csv_file: 'config/missing.csv' not found")
        assert 'missing.csv' in planner.diagnostics.reasons['parameters']
        assert planner.published == 3 and planner.diagnostics.level == 'OK'
    finally:
        planner.destroy_node()


def test_a_relative_route_file_without_an_install_names_the_current_directory(
        context, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    fake_share(monkeypatch, None)
    with pytest.raises(ParameterError) as refused:
        PathPlanner(context=context, parameter_overrides=[
            Parameter('path.type', value='route'),
            Parameter('path.route_file', value='config/lhd_cycle_route.csv')])
    assert f"tried {str(tmp_path / 'config' / 'lhd_cycle_route.csv')!r}" in str(refused.value)
