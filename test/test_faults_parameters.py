"""
Faults, parameters: every documented parameter of every node set wrong, at start and live.

The cases are generated from each node's ``ParamSpec`` table (``SPECS``/``PARAMETERS``), so a
parameter added to a node is covered without touching this file: for every spec a value of the
wrong type (and, for doubles, NaN, infinity and an integer where a double is expected), for every
bounded spec a value below and above its range, for every string an unknown choice or a blank.
On top come the known inconsistent combinations. At start the node refuses to start with a
one-line ``ParameterError`` naming the parameter; live, the set is refused with a reason and the
old values stay in force (checked on the parameter, on the node's validated values and on the
node's behaviour over real topics afterwards). One subprocess per executable checks that ``python
-m lhd_smpc.nodes.<node> --ros-args -p <bad>`` exits 2 with one line on stderr, no traceback.
"""

import math
import os
from pathlib import Path as FilePath
import subprocess
import sys

from lhd_smpc.estimation.settings import EkfSettings
from lhd_smpc.nodes import (kinematic_sim, path_planner, slip_estimator, switching_mpc,
                            tracking_error)
from lhd_smpc.nodes.conversions import path_to_msg, seconds_to_stamp
from lhd_smpc.nodes.parameters import NodeParameters, ParameterError
from lhd_smpc.path import ReferencePath
from lhd_smpc.slip import paper_harsh_switching
from lhd_smpc.tools.processes import start_process, stop_process
from lhd_smpc.vehicle import integrate, VehicleParams
import pytest
from rclpy.parameter import Parameter
from topic_driver import Driver

ROOT = FilePath(__file__).resolve().parents[1]

NODES = {
    'kinematic_sim': (kinematic_sim.KinematicSim, kinematic_sim.SPECS),
    'path_planner': (path_planner.PathPlanner, path_planner.PARAMETERS),
    'slip_estimator': (slip_estimator.SlipEstimator, slip_estimator.PARAMETERS),
    'switching_mpc': (switching_mpc.SwitchingMpc, switching_mpc.PARAMETERS),
    'tracking_error': (tracking_error.TrackingError, tracking_error.PARAMETERS),
}


def _shaped(spec, value):
    """Return ``value``, or a list of it as long as a list default."""
    return [value] * len(spec.default) if isinstance(spec.default, list) else value


def bad_values(spec):
    """Return ``[(label, value)]``: every way this one parameter can be wrong on its own."""
    default = spec.default
    cases = []
    if isinstance(default, bool):
        cases += [('string_for_bool', 'true'), ('integer_for_bool', 1)]
    elif isinstance(default, int):
        cases += [('double_for_integer', 2.5), ('string_for_integer', 'ten')]
    elif isinstance(default, float):
        cases += [('string_for_double', 'wrong'), ('integer_for_double', int(default)),
                  ('nan', math.nan), ('inf', math.inf), ('minus_inf', -math.inf)]
    elif isinstance(default, str):
        cases.append(('double_for_string', 1.5))
        if spec.choices:
            cases.append(('unknown_choice', 'no_such_choice'))
        elif default:  # a name that may not be blank (an empty default means optional)
            cases.append(('blank', '  '))
    elif isinstance(default, list):
        cases += [('string_for_list', 'wrong'), ('strings_for_doubles', ['a'] * len(default)),
                  ('nan_in_list', _shaped(spec, math.nan)),
                  ('inf_in_list', _shaped(spec, math.inf))]
    else:
        raise TypeError(f'{spec.name}: no cases for a default of type {type(default)}')
    integer = isinstance(default, int) and not isinstance(default, bool)
    if spec.low is not None:
        below = spec.low - 1 if integer else spec.low - max(1.0, abs(spec.low))
        cases.append(('below_range', _shaped(spec, below)))
    if spec.high is not None:
        above = spec.high + 1 if integer else spec.high + max(1.0, abs(spec.high))
        cases.append(('above_range', _shaped(spec, above)))
    return cases


SINGLE_CASES = [pytest.param(node, spec.name, value, id=f'{node}-{spec.name}-{label}')
                for node, (_, specs) in NODES.items() for spec in specs
                for label, value in bad_values(spec)]

# Known inconsistent combinations: (node, {name: value}, word the reason must hold).
COMBINATIONS = [
    ('kinematic_sim', {'gamma_min': 0.5, 'gamma_max': 0.2}, 'gamma_min'),
    ('kinematic_sim', {'gamma_min': 0.3, 'gamma_max': 0.3}, 'gamma_min'),
    ('kinematic_sim', {'gamma_max': 2.0}, 'gamma_max'),
    ('kinematic_sim', {'initial.articulation': 0.9}, 'initial.articulation'),
    ('kinematic_sim', {'gamma_min': -0.2, 'initial.articulation': -0.3},
     'initial.articulation'),
    ('kinematic_sim', {'slip.beta': [0.01, 0.02]}, 'slip.beta'),
    ('kinematic_sim', {'slip.type': 'piecewise_time', 'slip.times': [0.0, 10.0],
                       'slip.beta': [0.01]}, 'slip.beta'),
    ('kinematic_sim', {'slip.type': 'piecewise_time', 'slip.times': [10.0, 0.0],
                       'slip.beta': [0.01, 0.02]}, 'slip.times'),
    ('kinematic_sim', {'slip.type': 'piecewise_distance', 'slip.distances': [5.0, 1.0],
                       'slip.beta': [0.01, 0.02]}, 'slip.distances'),
    ('kinematic_sim', {'slip.type': 'regions', 'slip.boxes': [0.0, 0.0, 1.0],
                       'slip.beta': [0.01]}, 'slip.boxes'),
    ('kinematic_sim', {'slip.type': 'regions', 'slip.boxes': [1.0, 0.0, 0.0, 1.0],
                       'slip.beta': [0.01]}, 'slip.boxes'),
    ('kinematic_sim', {'slip.type': 'regions', 'slip.boxes': [0.0, 0.0, 1.0, 1.0],
                       'slip.beta': [0.01, 0.02]}, 'slip.beta'),
    ('kinematic_sim', {'slip.type': 'random_walk', 'slip.beta': [0.0],
                       'slip.limits': [0.09, -0.09]}, 'slip.limits'),
    ('kinematic_sim', {'slip.type': 'random_walk', 'slip.beta': [0.2],
                       'slip.limits': [-0.09, 0.09]}, 'slip.beta'),
    ('kinematic_sim', {'slip.type': 'constant', 'slip.beta': [0.01], 'slip.alpha_equal': False,
                       'slip.alpha': [0.01, 0.02]}, 'slip.alpha'),
    ('path_planner', {'path.type': 'waypoints', 'path.waypoints': [0.0, 0.0, 1.0]},
     'waypoints'),
    ('path_planner', {'path.type': 'waypoints', 'path.waypoints': [1.0, 1.0]}, 'waypoints'),
    ('path_planner', {'path.type': 'waypoints', 'path.waypoints': [1.0, 1.0, 1.0, 1.0]},
     'distinct'),
    ('path_planner', {'path.type': 'waypoints', 'path.waypoints': [0.0, 0.0, 5.0, 0.0],
                      'path.closed': True}, 'closed'),
    ('path_planner', {'path.type': 'line', 'path.start': [1.0, 1.0], 'path.end': [1.0, 1.0]},
     'end'),
    ('path_planner', {'path.type': 'line', 'path.start': [1.0]}, 'start'),
    ('path_planner', {'path.center': [1.0, 2.0, 3.0]}, 'center'),
    ('path_planner', {'path.type': 'csv', 'path.csv_file': ''}, 'csv_file'),
    ('path_planner', {'path.type': 'csv', 'path.csv_file': '/nonexistent/path.csv'},
     'csv_file'),
    ('path_planner', {'path.radius': 1000.0, 'sample_spacing': 0.001}, 'sample_spacing'),
    ('slip_estimator', {'slip_model': 'tied', 'initial_alpha': 0.01}, 'initial_alpha'),
    ('slip_estimator', {'change_rate': 0.5, 'change_interval': 2.0}, 'change_rate'),
    ('switching_mpc', {'control_horizon': 11}, 'control_horizon'),
    ('switching_mpc', {'prediction_horizon': 4}, 'control_horizon'),
    ('switching_mpc', {'slip_set_bounds': [0.04, 0.02, 0.09]}, 'slip_set_bounds'),
    ('switching_mpc', {'slip_set_bounds': [0.02, 0.02, 0.09]}, 'slip_set_bounds'),
    ('switching_mpc', {'mode_alpha': [0.01, 0.03]}, 'mode_alpha'),
    ('switching_mpc', {'mode_beta': [0.01, 0.03, 0.065, 0.08]}, 'mode_beta'),
    ('switching_mpc', {'gamma_min': 0.5, 'gamma_max': 0.2}, 'gamma_min'),
    ('switching_mpc', {'gamma_min': 0.3, 'gamma_max': 0.3}, 'gamma_min'),
    ('switching_mpc', {'gamma_max': 2.0}, 'gamma_max'),
    ('switching_mpc', {'q_weights': [1.0, 1.0]}, 'q_weights'),
    ('switching_mpc', {'error_bounds': [0.2]}, 'error_bounds'),
    ('switching_mpc', {'hysteresis': 0.05}, 'hysteresis'),
    ('switching_mpc', {'mode_beta': [0.03, 0.03, 0.065]}, 'mode_beta'),
]


def _combination_id(case):
    values = case.values if hasattr(case, 'values') else case
    node, overrides, _ = values
    return f'{node}-' + '-'.join(f'{name}={value}' for name, value in overrides.items())


def _combination_params():
    result = []
    for case in COMBINATIONS:
        if hasattr(case, 'values'):
            result.append(pytest.param(*case.values, marks=case.marks, id=_combination_id(case)))
        else:
            result.append(pytest.param(*case, id=_combination_id(case)))
    return result


def _parameters(overrides):
    return [Parameter(name, value=value) for name, value in overrides.items()]


def _validated(node):
    """Return the node's ``NodeParameters`` (the values it runs with)."""
    return next(value for value in vars(node).values() if isinstance(value, NodeParameters))


def _destroy(executor, *nodes):
    for node in nodes:
        executor.remove_node(node)
        node.destroy_node()


# ----------------------------------------------------------------------------------- at start
@pytest.mark.parametrize('node_name, name, value', SINGLE_CASES)
def test_a_bad_value_refuses_to_start_with_a_one_line_reason(context, node_name, name, value):
    node_class, _ = NODES[node_name]
    with pytest.raises(ParameterError) as refused:
        node_class(context=context, parameter_overrides=[Parameter(name, value=value)])
    message = str(refused.value)
    assert name in message, message
    assert '\n' not in message and 'Traceback' not in message


@pytest.mark.parametrize('node_name, overrides, word', _combination_params())
def test_an_inconsistent_combination_refuses_to_start(context, node_name, overrides, word):
    node_class, _ = NODES[node_name]
    with pytest.raises(ParameterError) as refused:
        node_class(context=context, parameter_overrides=_parameters(overrides))
    message = str(refused.value)
    assert word in message, message
    assert '\n' not in message


def test_every_spec_has_cases_and_the_defaults_start(context):
    for node_name, (node_class, specs) in NODES.items():
        for spec in specs:
            assert bad_values(spec), f'{node_name}.{spec.name}: no bad value generated'
        node = node_class(context=context)
        node.destroy_node()
    assert len(SINGLE_CASES) > 400


# ----------------------------------------------------------------------------------- live
# The inputs and outputs of every node, for the behaviour checks after refused sets.
DRIVEN = ('reference_path', 'odom', 'joint_states', 'slip_estimate', 'tracking_error',
          'tracking_reference', 'cmd_articulation')
RECORDED = ('odom', 'joint_states', 'slip_estimate', 'tracking_error', 'tracking_reference',
            'cmd_articulation_rate', 'predicted_path', 'reference_path')


def _works_kinematic_sim(node, driver, spin_until):
    # Lockstep from start_time 5.0: one command advances control_period = 0.2 s exactly as the
    # core integrates the default slip (beta = alpha = 0.01 before t = 50 s).
    assert spin_until(lambda: node.count_subscribers('odom') and node.count_publishers(
        'cmd_articulation'))
    driver.send_command(0.1, 5.0)
    assert spin_until(lambda: any(m.header.stamp == seconds_to_stamp(5.2)
                                  for m in driver.received['odom']))
    odom = [m for m in driver.received['odom'] if m.header.stamp == seconds_to_stamp(5.2)][0]
    expected, _ = integrate((0.0, 0.0, 0.0, 0.0), 2.0, 0.1, 0.01, 0.01, 0.2, VehicleParams())
    assert odom.pose.pose.position.x == pytest.approx(expected[0], abs=1e-12)
    assert odom.pose.pose.position.y == pytest.approx(expected[1], abs=1e-12)
    assert odom.child_frame_id == 'base_link'


def _works_path_planner(node, driver, spin_until):
    assert spin_until(lambda: driver.received['reference_path'])
    assert node.published == 1, 'a refused change must not re-publish'
    assert len(driver.received['reference_path'][-1].poses) == 630  # the default circle
    assert node.diagnostics.rejected['parameters'] > 0


def _works_slip_estimator(node, driver, spin_until):
    assert node.ekf.settings == EkfSettings()
    assert node._sync.tolerance == 0.05
    assert node._params.values['input_timeout'] == 1.0
    assert spin_until(lambda: driver.pub['odom'].get_subscription_count()
                      and driver.pub['joint_states'].get_subscription_count()
                      and node.count_subscribers('slip_estimate'))
    driver.send_pose(1.0, 0.0, 0.0, 0.0)
    assert spin_until(lambda: driver.received['slip_estimate'])
    assert driver.received['slip_estimate'][-1].header.stamp == seconds_to_stamp(1.0)


def _works_switching_mpc(node, driver, spin_until):
    assert node.controller.mpc_settings.control_horizon == 5
    assert spin_until(lambda: driver.connected('tracking_error', 'tracking_reference', 'odom',
                                               'joint_states', 'slip_estimate')
                      and node.count_subscribers('predicted_path'))
    driver.send_mpc_inputs(1.0)
    assert spin_until(lambda: driver.received['predicted_path'])
    assert len(driver.received['predicted_path'][-1].poses) == 11  # N_p + 1 still in force
    assert driver.received['cmd_articulation_rate'][-1] < -0.01


def _works_tracking_error(node, driver, spin_until):
    xy, yaw = ReferencePath.line((0.0, 0.0), (20.0, 0.0)).sample(0.1)
    driver.pub['reference_path'].publish(path_to_msg(xy, yaw, 'odom', seconds_to_stamp(0.0)))
    assert spin_until(lambda: node.path is not None and driver.pub['odom'].get_subscription_count()
                      and driver.pub['joint_states'].get_subscription_count()
                      and node.count_subscribers('tracking_reference'))
    driver.send_pose(1.0, 2.0, 0.3, 0.0)
    assert spin_until(lambda: driver.received['tracking_reference'])
    assert len(driver.received['tracking_reference'][-1].poses) == 11  # horizon still 10
    assert driver.received['tracking_error'][-1].vector.x == pytest.approx(0.3, abs=1e-6)


LIVE_BASE = {
    'kinematic_sim': {'start_time': 5.0, 'slip.type': 'piecewise_time'},
    'path_planner': {},
    'slip_estimator': {},
    'switching_mpc': {'trigger': 'input'},
    'tracking_error': {'pose_source': 'raw'},  # the driver publishes odom
}
WORKS = {'kinematic_sim': _works_kinematic_sim, 'path_planner': _works_path_planner,
         'slip_estimator': _works_slip_estimator, 'switching_mpc': _works_switching_mpc,
         'tracking_error': _works_tracking_error}


def _refused_live(node, parameters):
    """Set ``parameters`` together; return the list of problems (empty if properly refused)."""
    validated = _validated(node)
    before = dict(validated.values)
    names = [parameter.name for parameter in parameters]
    stored = {name: node.get_parameter(name).value for name in names}
    result = node.set_parameters_atomically(parameters)
    label = ', '.join(f'{p.name}={p.value!r}' for p in parameters)
    problems = []
    if result.successful:
        problems.append(f'{label}: accepted')
    elif not result.reason.strip():
        problems.append(f'{label}: refused without a reason')
    if validated.values != before:
        problems.append(f'{label}: the validated values changed')
    for name in names:
        if node.get_parameter(name).value != stored[name]:
            problems.append(f'{label}: {name} changed')
    return problems, result.reason


@pytest.mark.parametrize('node_name', sorted(NODES))
def test_bad_live_values_are_refused_and_the_old_values_stay_in_force(context, executor,
                                                                      spin_until, node_name):
    node_class, specs = NODES[node_name]
    node = node_class(context=context,
                      parameter_overrides=_parameters(LIVE_BASE[node_name]))
    executor.add_node(node)
    driver = Driver(context, executor, DRIVEN, RECORDED, 'parameter_faults_driver')
    try:
        problems = []
        for spec in specs:
            for label, value in bad_values(spec):
                found, reason = _refused_live(node, [Parameter(spec.name, value=value)])
                problems += [f'{label}: {problem}' for problem in found]
                if spec.read_only and 'read-only' not in reason:
                    problems.append(f'{spec.name} ({label}): read-only, but refused with '
                                    f'{reason!r}')
                elif not found and not (spec.name in reason or 'type' in reason):
                    problems.append(f'{spec.name} ({label}): the reason {reason!r} names '
                                    'neither the parameter nor the type')
        for case in COMBINATIONS:
            if hasattr(case, 'values'):
                continue  # the expected failures are checked at start only
            combination_node, overrides, word = case
            if combination_node != node_name:
                continue
            specs_by_name = {spec.name: spec for spec in specs}
            if any(specs_by_name[name].read_only for name in overrides):
                continue  # refused as read-only; the combination is checked at start
            found, reason = _refused_live(node, _parameters(overrides))
            problems += found
            if not found and word not in reason:
                problems.append(f'{overrides}: the reason {reason!r} does not name {word}')
        assert not problems, '\n'.join(problems)
        WORKS[node_name](node, driver, spin_until)
    finally:
        _destroy(executor, driver.node, node)


def test_a_live_change_that_breaks_consistency_with_the_current_values_is_refused(
        context, executor):
    mpc = switching_mpc.SwitchingMpc(context=context)
    sim = kinematic_sim.KinematicSim(context=context)
    try:
        # One parameter alone, inconsistent with the values already in force.
        problems, reason = _refused_live(mpc, [Parameter('prediction_horizon', value=3)])
        assert not problems and 'control_horizon' in reason, reason
        problems, reason = _refused_live(sim, [Parameter('slip.times', value=[0.0, 1.0])])
        assert not problems and 'slip.beta' in reason, reason
        assert sim.sim.slip is not None
        assert sim.sim.beta == paper_harsh_switching()['beta'][0]
        # The consistent pair is accepted together.
        assert mpc.set_parameters_atomically([Parameter('prediction_horizon', value=3),
                                              Parameter('control_horizon', value=2)]).successful
        assert mpc.controller.mpc_settings.prediction_horizon == 3
    finally:
        mpc.destroy_node()
        sim.destroy_node()


# ----------------------------------------------------------------------------------- processes
SUBPROCESS_CASES = [
    pytest.param(['-m', 'lhd_smpc.nodes.kinematic_sim'], ['initial.articulation:=1.0'],
                 'KinematicSim', 'initial.articulation', id='kinematic_sim'),
    pytest.param(['-m', 'lhd_smpc.nodes.path_planner'],
                 ['path.type:=waypoints', 'path.waypoints:=[1.0,1.0]'], 'PathPlanner',
                 'waypoints', id='path_planner'),
    pytest.param(['-m', 'lhd_smpc.nodes.slip_estimator'], ['heading_std:=small'],
                 'SlipEstimator', 'heading_std', id='slip_estimator'),
    pytest.param(['-m', 'lhd_smpc.nodes.tracking_error'], ['prediction_horizon:=0'],
                 'TrackingError', 'prediction_horizon', id='tracking_error'),
    pytest.param(['-m', 'lhd_smpc.nodes.switching_mpc'], ['control_horizon:=11'],
                 'SwitchingMpc', 'control_horizon', id='switching_mpc'),
    pytest.param(['-c', 'from lhd_smpc.nodes.switching_mpc import main; main()'],
                 ['control_horizon:=11'], 'SwitchingMpc', 'control_horizon',
                 id='switching_mpc_main'),
]


@pytest.fixture(scope='module')
def processes():
    """Start every subprocess case at once, each in its own process group; return them by id."""
    environment = dict(os.environ)
    environment['PYTHONPATH'] = os.pathsep.join(
        [str(ROOT)] + [p for p in environment.get('PYTHONPATH', '').split(os.pathsep) if p])
    assert environment['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert environment['ROS_DOMAIN_ID']
    started = {}
    for case in SUBPROCESS_CASES:
        command, arguments = case.values[0], case.values[1]
        ros_args = ['--ros-args'] + [item for argument in arguments for item in ('-p', argument)]
        started[case.id] = start_process(
            [sys.executable, *command, *ros_args], cwd=ROOT, env=environment,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield started
    finally:
        for process in started.values():
            stop_process(process)


@pytest.mark.parametrize('command, arguments, node_class, word', SUBPROCESS_CASES)
def test_an_executable_with_a_bad_parameter_exits_2_with_one_line(processes, request, command,
                                                                  arguments, node_class, word):
    process = processes[request.node.callspec.id]
    try:
        _, stderr = process.communicate(timeout=60.0)
    except subprocess.TimeoutExpired:
        stop_process(process)
        process.communicate()
        pytest.fail('the node started and ran instead of refusing')
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert process.returncode == 2, stderr
    assert 'Traceback' not in stderr
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f'[{node_class}] refusing to start: ') and word in lines[0], \
        lines[0]
