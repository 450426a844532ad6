"""Closed loops without ROS on the honest plant: the actuator lag, dead time and latency."""

import os

from lhd_smpc.metrics import summarize
from lhd_smpc.scenario import run, scenario_parameters
from lhd_smpc.tools.benchmarks.glitch import lateral_glitch
import numpy as np
import pytest

CONFIG = os.path.join(os.path.dirname(__file__), '..', 'config')
DURATION = 60.0


def loop(plant=(0.0, 0.0), told=(0.0, 0.0), controller='mpc', latency=0.0, pieces=1, **mpc):
    """Run the paper circle (noise 0.02 m, slip steps) on a plant; return its metrics."""
    parameters = scenario_parameters(CONFIG, os.path.join(CONFIG, 'paper_circle.yaml'))
    sim, control = parameters['kinematic_sim'], parameters['switching_mpc']
    sim['actuator_time_constant'], sim['actuator_delay'] = plant
    sim['localization.latency'] = latency
    sim['measurements_per_command'] = pieces
    control['actuator_time_constant'], control['actuator_delay'] = told
    control['controller'] = controller
    control.update(mpc)
    trace = run(parameters, duration=DURATION).trace
    metrics = summarize(trace)
    metrics['rms_du'] = float(np.sqrt(np.mean(np.square(np.diff(trace.u)))))
    return metrics


def test_mpc_told_the_lag_and_dead_time_tracks_the_hydraulic_actuator():
    told = loop(plant=(0.3, 0.1), told=(0.3, 0.1))
    assert told['gamma_violations'] == 0 and told['non_finite_commands'] == 0
    assert told['rms_e_d_m'] < 0.025, told['rms_e_d_m']
    assert told['max_e_d_m'] < 0.1, told['max_e_d_m']


def test_mpc_with_the_ideal_actuator_model_fails_on_the_hydraulic_actuator():
    # The same plant with the paper's ideal actuator model and no identification: what the
    # issue measured (a limit cycle between the articulation bounds).
    blind = loop(plant=(0.3, 0.1), actuator_identification=False)
    assert blind['rms_e_d_m'] > 0.2, blind['rms_e_d_m']


def test_default_settings_told_nothing_stay_stable_on_the_hydraulic_actuator():
    # tau 0.3 s + 0.1 s dead time, the controller told nothing (every switching_mpc default):
    # bounded and no limit cycle, in the error and in the command's change per period (the
    # limit cycle of the ideal model: RMS e_d above 1 m, RMS du about 0.2 rad/s).
    default = loop(plant=(0.3, 0.1))
    assert default['gamma_violations'] == 0 and default['non_finite_commands'] == 0
    assert default['rms_e_d_m'] < 0.05, default['rms_e_d_m']
    assert default['max_e_d_m'] < 0.15, default['max_e_d_m']
    assert default['rms_du'] < 0.16, default['rms_du']


def test_mpc_predicts_through_the_localisation_latency_from_the_stamps():
    late = loop(plant=(0.3, 0.1), told=(0.3, 0.1), latency=0.15, pieces=4)
    assert late['rms_e_d_m'] < 0.03, late['rms_e_d_m']
    assert late['max_e_d_m'] < 0.12, late['max_e_d_m']


@pytest.mark.parametrize('tau', [0.15, 0.45])
def test_mpc_told_a_time_constant_half_off_stays_stable(tau):
    off = loop(plant=(0.3, 0.1), told=(tau, 0.1))
    assert off['rms_e_d_m'] < 0.05, off['rms_e_d_m']


def test_pure_pursuit_with_the_same_compensation_tracks_the_hydraulic_actuator():
    told = loop(plant=(0.3, 0.1), told=(0.3, 0.1), controller='pure_pursuit',
                actuator_identification=False)
    blind = loop(plant=(0.3, 0.1), controller='pure_pursuit', actuator_identification=False)
    assert told['rms_e_d_m'] < 0.05, told['rms_e_d_m']
    assert blind['rms_e_d_m'] > 10.0 * told['rms_e_d_m'], blind['rms_e_d_m']


def test_pure_pursuit_told_nothing_identifies_the_hydraulic_actuator_and_stays_stable():
    # tau 0.3 s + 0.1 s dead time, every switching_mpc default but the controller: pure
    # pursuit identifies the lag and the dead time as the MPC does (with the ideal model it
    # diverges: the test above), from 20 Hz joint_states (the robustness benchmark's; at 5 Hz
    # the first fit comes after 20 samples, 4 s, into a rate-saturated limit cycle).
    default = loop(plant=(0.3, 0.1), controller='pure_pursuit', pieces=4)
    assert default['gamma_violations'] == 0 and default['non_finite_commands'] == 0
    assert default['rms_e_d_m'] < 0.05, default['rms_e_d_m']
    assert default['max_e_d_m'] < 0.15, default['max_e_d_m']


def test_ideal_actuator_with_zero_settings_is_the_paper_loop_bit_for_bit():
    parameters = scenario_parameters(CONFIG, os.path.join(CONFIG, 'paper_circle.yaml'))
    plain = run(parameters, duration=10.0).trace
    for node in ('kinematic_sim', 'switching_mpc'):
        parameters[node]['actuator_time_constant'] = 0.0
        parameters[node]['actuator_delay'] = 0.0
    zero = run(parameters, duration=10.0).trace
    for name in ('x', 'y', 'u', 'beta_hat'):
        assert np.array_equal(getattr(plain, name), getattr(zero, name)), name


@pytest.mark.parametrize('delay', [0.1, 0.2])
def test_mpc_identifies_a_pure_dead_time_from_5_hz_joint_states(delay):
    # One joint_states per control period: a dead time shorter than a sample interval (or
    # equal to it) shows only in how much of the last command a mean rate holds. With the
    # step coefficient free it fitted as no dead time at all, and 0.2 s left the loop in a
    # limit cycle (RMS e_d 0.27 m).
    identified = loop(plant=(0.0, delay), pieces=1)
    assert identified['rms_e_d_m'] < 0.03, identified['rms_e_d_m']
    assert identified['gamma_violations'] == 0


def test_mpc_identifying_the_actuator_online_tracks_without_being_told():
    identified = loop(plant=(0.3, 0.1), actuator_identification=True)
    assert identified['rms_e_d_m'] < 0.05, identified['rms_e_d_m']
    assert identified['gamma_violations'] == 0


@pytest.mark.parametrize('pose_source', ['filtered', 'gated'])
def test_pure_pursuit_steers_from_the_pose_source_so_a_gated_glitch_moves_nothing(pose_source):
    # A 0.5 m, 1 s localisation glitch the slip EKF's gate rejects: pure pursuit reads the
    # same pose as tracking_error, so it does not follow the glitch; on the raw fix it does.
    def peak(source, glitch):
        parameters = scenario_parameters(CONFIG, os.path.join(CONFIG, 'paper_circle.yaml'))
        parameters['switching_mpc']['controller'] = 'pure_pursuit'
        parameters['tracking_error']['pose_source'] = source
        trace = run(parameters, duration=30.0, measurement_transform=glitch).trace
        return float(np.max(np.abs(trace.e_d[trace.t >= 10.0])))

    glitch = lateral_glitch(15.0, 1.0)
    clean, glitched = peak(pose_source, None), peak(pose_source, glitch)
    assert glitched - clean < 0.04, (clean, glitched)
    assert peak('raw', glitch) - peak('raw', None) > 0.2
