"""
The closed loop: all five nodes over real topics in lockstep, and the same loop without ROS.

Issue 7's tests: the ROS loop is exactly the core loop (so the core's numbers are the ROS
numbers), the slip-aware controller holds the tracking bound where the paper's keeps an offset,
and the paper scenario meets its targets.
"""

from lhd_smpc.metrics import summarize
from lhd_smpc.nodes.bringup import config_path
from lhd_smpc.scenario import run, scenario_parameters
from lhd_smpc.tools.benchmarks import glitch
from lhd_smpc.tools.report import _control_instants, PAPER_ERRORS, run_once, trace_of
import numpy as np
import pytest

CONFIG = config_path('paper_circle.yaml')
CONSTANT_SLIP = {'kinematic_sim': {'slip.type': 'constant', 'slip.beta': [0.06]}}


def _merge(*tables):
    merged = {}
    for table in tables:
        for node, values in table.items():
            merged.setdefault(node, {}).update(values)
    return merged


def _parameters(overrides):
    base = scenario_parameters(str(CONFIG.parent), str(CONFIG))
    return {node: {**values, **overrides.get(node, {})} for node, values in base.items()}


@pytest.fixture(scope='module')
def core_metrics():
    """
    Give the metrics of the 400 s core loop, by the overrides: ``metrics(overrides)``.

    The core loop is deterministic: each set of overrides runs once per module, however many
    tests read its metrics.
    """
    runs = {}

    def metrics(overrides):
        key = repr(sorted((node, sorted(values.items())) for node, values in overrides.items()))
        if key not in runs:
            runs[key] = summarize(run(_parameters(overrides)).trace)
        return runs[key]
    return metrics


def _ros_trace(overrides, duration):
    recorder, _ = run_once(CONFIG, overrides, duration)
    trace, _ = trace_of(recorder, _parameters(overrides), duration)
    return trace


# On the articulation bound (0.15 rad, the circle needs about 0.14) the rate of the last RK4
# step is 0 while the mean applied rate is not: both loops give the EKF the mean (given the
# last step's rate, the core's beta_hat was 0.008 rad off). There the QPs' active set turns
# rounding-level differences into ones up to the solver's tolerance (with ten measurements
# per period tracking_error also projects at the in-between stamps it pairs, which the core
# does not), so the bound cases compare to 1e-6.
BOUND = {'kinematic_sim': {'gamma_max': 0.15}, 'switching_mpc': {'gamma_max': 0.15}}
# The simulator re-publishes a state nobody answered within resend_period wall seconds, and the
# MPC answers a state received three times itself (the recovery after a restart). On a busy
# machine one step of the ten-measurement loop took that long, and the answer came from the
# recovery instead of the step; here the comparison must not depend on the machine's speed, so
# the recovery stays out of it (it has its own tests: test_faults_restart.py).
NO_RESEND = {'kinematic_sim': {'resend_period': 600.0}}
# The paper scenario tracks the gated pose (odometry/gated); the filtered pose
# (odometry/filtered, the node default and realtime.yaml's) at 5 Hz and 50 Hz too.
FILTERED = {'tracking_error': {'pose_source': 'filtered'}}


@pytest.mark.parametrize('per_command, extra', [(1, {}), (10, {}), (1, FILTERED),
                                                (10, FILTERED), (1, BOUND), (10, BOUND)])
def test_ros_lockstep_loop_equals_the_core_loop(per_command, extra):
    duration = 20.0
    overrides = _merge({'kinematic_sim': {'measurements_per_command': per_command}}, extra)
    ros = _ros_trace(_merge(overrides, NO_RESEND), duration)
    core = run(_parameters(overrides), duration=duration).trace
    assert ros.t.size == core.t.size == 101
    bound = extra is BOUND
    for name in ('x', 'y', 'gamma', 'u', 'beta_hat', 'alpha_hat', 'e_d', 'e_h', 'e_c'):
        np.testing.assert_allclose(getattr(ros, name), getattr(core, name), rtol=0,
                                   atol=1e-6 if bound else 1e-9, err_msg=name)
    if bound:
        assert np.count_nonzero(core.gamma >= 0.15 - 1e-9) >= 5, 'the bound must be reached'


def test_over_ros_slip_aware_holds_the_bound_where_the_paper_mpc_keeps_an_offset():
    duration = 30.0
    aware = summarize(_ros_trace(CONSTANT_SLIP, duration), settle_time=15.0)
    paper = summarize(_ros_trace(_merge(CONSTANT_SLIP, PAPER_ERRORS), duration),
                      settle_time=15.0)
    for metrics in (aware, paper):
        assert metrics['non_finite_commands'] == 0
        assert metrics['gamma_violations'] == 0
    assert aware['max_e_d_m'] < 0.1, f'slip-aware max |e_d| {aware["max_e_d_m"]:.3f} m'
    assert aware['rms_e_d_m'] < 0.03, f'slip-aware RMS e_d {aware["rms_e_d_m"]:.4f} m'
    assert paper['rms_e_d_m'] > 2.0 * aware['rms_e_d_m'], (
        f'paper RMS e_d {paper["rms_e_d_m"]:.4f} m, slip-aware {aware["rms_e_d_m"]:.4f} m')


@pytest.mark.parametrize('controller', ['slip_aware', 'pure_pursuit'])
def test_paper_scenario_meets_the_issue_targets_without_ros(core_metrics, controller):
    overrides = {'switching_mpc': {'controller': 'pure_pursuit'}} \
        if controller == 'pure_pursuit' else {}
    result = core_metrics(overrides)
    paper = core_metrics(PAPER_ERRORS)
    assert result['duration_s'] == pytest.approx(400.0)
    assert result['non_finite_commands'] == 0 and result['gamma_violations'] == 0
    if controller == 'slip_aware':
        assert result['rms_e_d_m'] <= 0.02, f'RMS e_d {result["rms_e_d_m"]:.4f} m'
        assert result['max_e_d_m'] <= 0.1, f'max |e_d| {result["max_e_d_m"]:.3f} m'
        assert paper['rms_e_d_m'] >= 4.0 * result['rms_e_d_m'], (
            f'paper RMS e_d {paper["rms_e_d_m"]:.4f} m vs {result["rms_e_d_m"]:.4f} m')
    else:
        # The geometric baseline: as good as the slip-aware MPC on this circle, and better than
        # the paper's MPC (the reason the README reports it beside the paper's).
        assert result['rms_e_d_m'] < paper['rms_e_d_m']


def test_faster_odometry_sharpens_the_slip_estimate_and_the_tracking(core_metrics):
    control_rate = core_metrics({})
    odometry = core_metrics({'kinematic_sim': {'measurements_per_command': 10}})
    assert odometry['rms_beta_error_rad'] < 0.85 * control_rate['rms_beta_error_rad'], (
        odometry['rms_beta_error_rad'], control_rate['rms_beta_error_rad'])
    assert odometry['rms_e_d_m'] < 0.9 * control_rate['rms_e_d_m'], (
        odometry['rms_e_d_m'], control_rate['rms_e_d_m'])
    assert odometry['max_e_d_m'] < control_rate['max_e_d_m']


def test_the_report_samples_the_control_instants_and_refuses_a_lost_one():
    stamps = [3.0 + 0.05 * k for k in range(13)]  # 3.0 to 3.6 s, four states per period
    assert _control_instants(stamps, 0.2) == pytest.approx([3.0, 3.2, 3.4, 3.6])
    with pytest.raises(RuntimeError, match='after 3.200 s'):
        _control_instants([s for s in stamps if abs(s - 3.4) > 1e-9], 0.2)


@pytest.mark.parametrize('per_command', [1, 10])
def test_a_localisation_glitch_hardly_moves_the_vehicle_with_the_filtered_pose(per_command):
    """Issue 16: a 0.5 m glitch for 1 s adds at most 0.04 m to max |e_d| (raw: far more)."""
    added = {}
    for source in ('filtered', 'gated', 'raw'):
        values = glitch.parameters({'tracking_error': {'pose_source': source},
                                    'kinematic_sim': {'measurements_per_command': per_command}})
        _, added[source] = glitch.added_max_error(values, starts=(20.1,), duration=30.0)
    assert max(added['filtered']) <= glitch.TARGET, added
    assert max(added['gated']) <= glitch.TARGET, added
    assert min(added['raw']) > 0.2, added


@pytest.mark.parametrize('controller', ['pure_pursuit', 'mpc'])
def test_over_ros_the_controller_told_nothing_identifies_the_hydraulic_actuator(controller):
    # tau 0.3 s + 0.1 s dead time, 20 Hz joint_states, switching_mpc told nothing: the node
    # gives the controller the joint_states velocity, it identifies the actuator and predicts
    # through it (with the ideal model pure pursuit diverges, test_actuator_loop.py), as the
    # core does: both fit the first estimate inside the step, before its command, and use it
    # at once; every later fit runs after the step's command is out and retunes from the next
    # step on.
    duration = 30.0
    overrides = {'kinematic_sim': {'actuator_time_constant': 0.3, 'actuator_delay': 0.1,
                                   'measurements_per_command': 4},
                 'switching_mpc': {'controller': controller}}
    ros = _ros_trace(_merge(overrides, NO_RESEND), duration)
    core = run(_parameters(overrides), duration=duration).trace
    metrics = summarize(ros, settle_time=8.0)
    assert metrics['gamma_violations'] == 0 and metrics['non_finite_commands'] == 0
    assert metrics['rms_e_d_m'] < 0.05, metrics['rms_e_d_m']
    assert metrics['max_e_d_m'] < 0.15, metrics['max_e_d_m']
    for name in ('x', 'y', 'u', 'e_d'):
        np.testing.assert_allclose(getattr(ros, name), getattr(core, name), rtol=0,
                                   atol=1e-6, err_msg=name)
