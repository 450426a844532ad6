"""The robustness benchmark's grid and one of its runs (the numbers are printed, not asserted)."""

import math

from lhd_smpc.tools.benchmarks import robustness
import pytest


def test_grid_is_the_issue_grid():
    cases = robustness.plant_cases()
    actuator = {(tau, delay) for label, tau, delay, plant in cases if not plant}
    assert actuator == {(tau, delay) for tau in (0.0, 0.1, 0.2, 0.3, 0.5)
                        for delay in (0.0, 0.1, 0.2)}
    latencies = {plant['localization.latency'] for _, _, _, plant in cases
                 if 'localization.latency' in plant}
    assert latencies == {0.05, 0.15}
    glitches = [plant for _, _, _, plant in cases if 'localization.glitch_offset' in plant]
    assert glitches and all(math.hypot(*plant['localization.glitch_offset']) == 0.5
                            and plant['localization.glitch_duration'] == 1.0
                            for plant in glitches)


def test_controller_knowledge_maps_to_the_mpc_parameters():
    assert robustness.told('told', 0.3, 0.1) == {
        'actuator_time_constant': 0.3, 'actuator_delay': 0.1, 'actuator_identification': False}
    assert robustness.told('tau +50%', 0.3, 0.1)['actuator_time_constant'] == \
        pytest.approx(0.45)
    assert robustness.told('tau -50%', 0.3, 0.1)['actuator_time_constant'] == \
        pytest.approx(0.15)
    assert robustness.told('nothing', 0.3, 0.1) == {}
    assert robustness.told('nothing, fixed', 0.3, 0.1) == {
        'actuator_time_constant': 0.0, 'actuator_delay': 0.0, 'actuator_identification': False}
    assert robustness.knowledge_of(0.0, 0.0) == ('told', 'nothing')


def test_one_run_measures_the_true_errors_and_the_command_change():
    case = next(case for case in robustness.plant_cases() if case[0] == 'tau 0.3 d 0.1')
    key, metrics = robustness.measure(('paper circle', 'paper_circle.yaml', 12.0, case, 'told',
                                       'slip-aware MPC', {}))
    assert key == ('paper circle', 'tau 0.3 d 0.1', 'told', 'slip-aware MPC')
    assert 0.0 < metrics['rms_e_d_m'] < 0.1 and 0.0 < metrics['rms_du'] < 0.5
    assert metrics['gamma_violations'] == 0
