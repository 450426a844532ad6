"""Tests of the mode selection and of the switching controller in closed loop."""

import math

from lhd_smpc import switching, vehicle
from lhd_smpc.actuator import ActuatorParams
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.mpc import Mpc, MpcSettings, SOLVERS
from lhd_smpc.switching import (ModeSelector, slip_set, SwitchingController,
                                SwitchingSettings)
import numpy as np
import pytest

PARAMS = vehicle.VehicleParams()


def test_slip_set_holds_the_paper_sets():
    bounds = (0.02, 0.04, 0.09)
    assert slip_set(0.0, bounds) == (0, False)
    assert slip_set(0.02, bounds) == (0, False)
    assert slip_set(0.0201, bounds) == (1, False)
    assert slip_set(0.09, bounds) == (2, False)
    assert slip_set(0.1, bounds) == (2, True)


def _count_switches(settings, betas, period=0.2):
    selector = ModeSelector(settings)
    modes = []
    switches = 0
    for k, beta in enumerate(betas):
        mode, switched, _ = selector.select(beta, k * period)
        switches += switched
        modes.append(mode)
    return switches, modes


def test_hysteresis_prevents_chattering_when_beta_oscillates_across_a_boundary():
    betas = 0.02 + 0.003 * np.sin(np.arange(200) * 1.3)      # crosses 0.02 again and again
    plain, _ = _count_switches(SwitchingSettings(hysteresis=0.0, dwell_time=0.0), betas)
    banded, modes = _count_switches(SwitchingSettings(hysteresis=0.005, dwell_time=0.0), betas)
    assert plain > 50, f'without hysteresis the mode chatters ({plain} switches)'
    assert banded == 0, f'{banded} switches with a 0.005 rad band'
    # A real change beyond the band still switches, at once.
    switches, modes = _count_switches(SwitchingSettings(hysteresis=0.005, dwell_time=0.0),
                                      [0.01, 0.01, 0.026, 0.026])
    assert modes == [0, 0, 1, 1] and switches == 1


def test_dwell_time_spaces_the_switches():
    betas = [0.01, 0.05] * 20                                  # would switch every step
    switches, modes = _count_switches(SwitchingSettings(hysteresis=0.0, dwell_time=1.0), betas)
    changes = [k for k in range(1, len(modes)) if modes[k] != modes[k - 1]]
    assert switches == len(changes) and switches > 0
    assert min(np.diff(changes)) * 0.2 >= 1.0 - 1e-9


def test_slip_beyond_the_last_set_selects_the_last_mode_and_raises_the_flag():
    selector = ModeSelector(SwitchingSettings(dwell_time=0.0))
    assert selector.select(0.12, 0.0) == (2, False, True)
    assert selector.select(-0.05, 0.2)[2] is False


def test_one_mode_is_the_non_switching_controller():
    controller = SwitchingController(MpcSettings(), SwitchingSettings(switching=False), PARAMS)
    assert len(controller.controllers) == 1
    result = controller.step(np.zeros(3), 0.0, 2.0, np.zeros(10), 0.0, 0.08)
    assert result.mode == 1 and not result.switched and not result.beyond_last_set
    single = SwitchingController(MpcSettings(), SwitchingSettings(
        slip_set_bounds=(0.09,), mode_alpha=(0.0,), mode_beta=(0.0,)), PARAMS)
    assert single.step(np.zeros(3), 0.0, 2.0, np.zeros(10), 0.0, 0.1).beyond_last_set


@pytest.mark.parametrize('kwargs, match', [
    ({'slip_set_bounds': (0.04, 0.02, 0.09)}, 'increasing'),
    ({'slip_set_bounds': ()}, 'slip_set_bounds'),
    ({'slip_set_bounds': (0.0, 0.04, 0.09)}, 'slip_set_bounds'),
    ({'mode_beta': (0.01, 0.03)}, 'mode_beta'),
    ({'mode_alpha': (0.01, float('nan'), 0.05)}, r'mode_alpha\[1\]'),
    ({'hysteresis': -0.001}, 'hysteresis'),
    ({'hysteresis': 0.015}, 'hysteresis'),
    ({'dwell_time': -1.0}, 'dwell_time'),
])
def test_switching_settings_refuse_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SwitchingSettings(**kwargs)


@pytest.mark.parametrize('kwargs, match', [
    ({'errors': [0.0, math.nan, 0.0]}, 'errors'),
    ({'errors': [0.0, 0.0]}, 'errors'),
    ({'curvature_preview': np.zeros(9)}, 'curvature_preview'),
    ({'gamma': math.inf}, 'gamma'),
    ({'beta_hat': math.nan}, 'beta_hat'),
    ({'speed': math.nan}, 'speed'),
    ({'errors': [1e30, 0.0, 0.0]}, 'e_d'),
    ({'beta_hat': 10.0}, 'beta_hat'),
])
def test_step_refuses_non_finite_or_misshaped_input(kwargs, match):
    controller = SwitchingController()
    args = {'errors': np.zeros(3), 'gamma': 0.0, 'speed': 2.0,
            'curvature_preview': np.zeros(10), 'alpha_hat': 0.0, 'beta_hat': 0.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        controller.step(**args)


@pytest.mark.parametrize('solver', SOLVERS)
def test_switch_is_bumpless_the_new_mode_starts_from_the_last_input(solver):
    """Across a switch the input moves no more than between two steps of one mode."""
    settings = MpcSettings(r_weight=100.0, solver=solver)
    controller = SwitchingController(settings, SwitchingSettings(dwell_time=0.0), PARAMS)
    errors = np.array([-0.1, -0.05, 0.0])
    inputs = [controller.step(errors, 0.0, 2.0, np.zeros(10), 0.0, 0.01).u for _ in range(8)]
    assert controller.mode == 1 and abs(inputs[-1]) > 0.05
    result = controller.step(errors, 0.0, 2.0, np.zeros(10), 0.0, 0.06)
    assert result.switched and result.mode == 3
    step_in_mode = abs(inputs[-1] - inputs[-2])
    assert abs(result.u - inputs[-1]) <= 1.5 * step_in_mode + 1e-6
    # A fresh controller in mode 3 starts from u = 0 instead: far from the last input.
    fresh = SwitchingController(settings, SwitchingSettings(dwell_time=0.0), PARAMS)
    jump = abs(fresh.step(errors, 0.0, 2.0, np.zeros(10), 0.0, 0.06).u - inputs[-1])
    assert jump > 5.0 * step_in_mode


def _circle_errors(state, radius, alpha, beta, definition):
    """Return the errors on the circle of center ``(0, radius)``, run counter-clockwise."""
    x, y, theta, gamma = state
    e_d = radius - math.hypot(x, y - radius)
    theta_p = math.atan2(y - radius, x) + math.pi / 2
    e_h = wrap_angle(theta + (beta if definition == 'slip_aware' else 0.0) - theta_p)
    e_c = float(vehicle.steady_state_curvature(gamma, alpha, beta, PARAMS)) - 1.0 / radius
    return np.array([e_d, e_h, e_c])


def _circle_run(model, slip, steps, radius=10.0, solver='osqp', ripple=0.0,
                unconstrained_first=True, **settings):
    """
    Close the loop on the circle with vehicle.integrate; the slip is known exactly.

    :return: ``(lateral, modes, iterations)``: ``e_d``, the mode and the solver's iterations
        of every step

    :param ripple: relative ripple of the curvature preview, varying from step to step
    :param unconstrained_first: :class:`lhd_smpc.mpc.Mpc`'s, for every mode
    :param settings: more :class:`lhd_smpc.mpc.MpcSettings` fields
    """
    definition = 'slip_aware' if model == 'slip_aware' else 'paper'
    controller = SwitchingController(MpcSettings(model=model, error_definition=definition,
                                                 solver=solver, **settings),
                                     SwitchingSettings(), PARAMS,
                                     unconstrained_first=unconstrained_first)
    state = np.zeros(4)
    lateral, modes, iterations = [], [], []
    for k in range(steps):
        alpha, beta = slip(k * 0.2)
        errors = _circle_errors(state, radius, alpha, beta, definition)
        preview = (1.0 + ripple * np.sin(k + np.arange(10))) / radius
        result = controller.step(errors, state[3], 2.0, preview, alpha, beta)
        assert np.isfinite(result.u) and result.status == 'solved'
        state, _ = vehicle.integrate(state, 2.0, result.u, alpha, beta, 0.2, PARAMS)
        lateral.append(errors[0])
        modes.append(result.mode)
        iterations.append(result.iterations)
    return np.array(lateral), modes, np.array(iterations)


@pytest.mark.parametrize('solver', SOLVERS)
def test_slip_aware_has_no_steady_offset_on_a_circle_paper_keeps_13cm(solver):
    """Constant known slip beta 0.06, alpha 0.03 on the paper circle (R 10 m, v 2 m/s)."""
    offsets = {}
    for model in ('slip_aware', 'paper'):
        lateral, modes, _ = _circle_run(model, lambda t: (0.03, 0.06), 250, solver=solver)
        offsets[model] = abs(lateral[-50:].mean())
        assert np.ptp(lateral[-50:]) < 1e-3, f'{model}: not settled'
        assert modes[-1] == 3
    assert offsets['slip_aware'] < 0.001, \
        f'slip-aware steady offset {offsets["slip_aware"]:.4f} m, expected < 0.001 m'
    assert offsets['paper'] > 0.1, \
        f'paper model steady offset {offsets["paper"]:.4f} m, expected > 0.1 m (about 0.13)'


@pytest.mark.parametrize('solver', SOLVERS)
def test_slip_steps_rms_lateral_error_slip_aware_under_1cm_paper_over_5cm(solver):
    """Slip steps 0.01-0.07 every 10 s (alpha = beta), switching through the three modes."""
    levels = [0.01, 0.03, 0.05, 0.07, 0.03, 0.01]

    def slip(t):
        beta = levels[min(int(t // 10.0), len(levels) - 1)]
        return beta, beta

    rms = {}
    for model in ('slip_aware', 'paper'):
        lateral, modes, _ = _circle_run(model, slip, 300, solver=solver)
        rms[model] = math.sqrt(np.mean(lateral[25:] ** 2))
        assert set(modes) == {1, 2, 3}
    assert rms['slip_aware'] < 0.01, f'slip-aware RMS e_d {rms["slip_aware"]:.4f} m'
    assert rms['paper'] > 0.05, f'paper RMS e_d {rms["paper"]:.4f} m'


@pytest.mark.parametrize('settings', [{}, {'actuator_delay': 0.1}])
@pytest.mark.parametrize('model', ('slip_aware', 'paper'))
def test_the_unconstrained_optimum_first_closes_the_loop_as_daqp_on_every_step(model,
                                                                               settings):
    """The slip steps through the three modes, the preview varying: the same loop to 1e-9."""
    levels = [0.01, 0.03, 0.05, 0.07, 0.03, 0.01]

    def slip(t):
        beta = levels[min(int(t // 10.0), len(levels) - 1)]
        return beta, beta

    runs = [_circle_run(model, slip, 300, solver='daqp', ripple=0.01, unconstrained_first=first,
                        **settings) for first in (True, False)]
    np.testing.assert_allclose(runs[0][0], runs[1][0], rtol=0.0, atol=1e-9)
    assert runs[0][1] == runs[1][1]
    # The shortcut was taken (0 iterations) on some steps, and only with it.
    assert (runs[0][2] == 0).any() and (runs[1][2] > 0).all()


def test_a_retune_keeps_every_modes_options_and_changes_the_settings_with_the_modes(
        monkeypatch):
    controller = SwitchingController(MpcSettings(solver='daqp'), SwitchingSettings(), PARAMS,
                                     fast=False, unconstrained_first=False)
    old = controller.controllers
    controller.use_actuator(ActuatorParams(0.3, 0.1))
    assert controller.mpc_settings.actuator_time_constant == 0.3
    assert controller.mpc_settings.actuator_delay == 0.1
    for mpc, previous in zip(controller.controllers, old):
        assert mpc is not previous and mpc.settings is controller.mpc_settings
        assert not mpc.fast and not mpc.unconstrained_first
    # A mode that cannot be built leaves the settings and the modes as they were.
    built = []

    def failing(*args):
        built.append(args)
        if len(built) == 2:
            raise RuntimeError('solver setup failed')
        return Mpc(*args)

    before, modes = controller.mpc_settings, controller.controllers
    monkeypatch.setattr(switching, 'Mpc', failing)
    with pytest.raises(RuntimeError):
        controller.use_actuator(ActuatorParams(0.5, 0.2))
    assert controller.mpc_settings is before and controller.controllers is modes


def test_dead_time_prediction_moves_the_preview_and_keeps_e_c_relative_to_it():
    controller = SwitchingController(MpcSettings(actuator_delay=0.1), SwitchingSettings())
    preview = np.array([0.05] + [0.07] * 9)
    x0, moved = controller._predict(controller.controllers[0].model, np.zeros(3), 0.0, 2.0,
                                    preview, 0.0, 1.0, 1.0)
    # Half a period ahead: the preview half-way to the next curvature, e_c measured against it.
    assert moved[0] == pytest.approx(0.06) and moved[1] == pytest.approx(0.07)
    assert x0[2] == pytest.approx(-0.01)
    assert controller.compensated == pytest.approx(0.1)
