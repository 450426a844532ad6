"""Tests of the slip EKF core (lhd_smpc.estimation), without ROS."""

import math
from pathlib import Path

from lhd_smpc.estimation.ekf import SlipEKF
from lhd_smpc.estimation.estimate import filtered_pose, gated_pose
from lhd_smpc.estimation.process import (ALPHA, BETA, derivative_and_jacobian, residual, SLIP,
                                         THETA, transition, transition_batch,
                                         yaw_rate_gradient)
from lhd_smpc.estimation.settings import EkfSettings
from lhd_smpc.estimation.trigger import ChangeTrigger, DRIFT
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.tools.benchmarks.ekf import circle_run, metrics, Noise, PAPER_SCHEDULE
from lhd_smpc.tools.benchmarks.ekf_seeds import settle_by_size
from lhd_smpc.tools.benchmarks.imm import ImmSlipEstimator
from lhd_smpc.vehicle import integrate, state_derivative, steady_articulation, VehicleParams
import numpy as np
import pytest

PARAMS = VehicleParams()
# Wide limits: the plant must not saturate where the filter's model does not.
FREE = VehicleParams(gamma_min=-1.5, gamma_max=1.5, gamma_rate_max=10.0)


def random_states(rng, count):
    """Random states [x, y, theta, gamma, alpha, beta] and inputs (v, u)."""
    for _ in range(count):
        state = np.array((rng.normal(0.0, 5.0), rng.normal(0.0, 5.0), rng.uniform(-3.0, 3.0),
                          rng.uniform(-0.7, 0.7), rng.uniform(-0.1, 0.1),
                          rng.uniform(-0.1, 0.1)))
        yield state, rng.uniform(-2.5, 2.5), rng.uniform(-0.5, 0.5)


def straight_run(ekf, beta, duration, period=0.2, speed=2.0, alpha=None, seed=0,
                 noise=Noise(), start=0.0, state=None, heading=0.0):
    """
    Drive straight (gamma = 0) under constant slip; feed noisy measurements to ``ekf``.

    Without ``state`` the first measurement is at ``start`` of the initial state; with it, the
    run continues from ``state`` (the state one ``period`` before ``start``).
    """
    rng = np.random.default_rng(seed)
    alpha = beta if alpha is None else alpha
    fresh = state is None
    state = np.array((0.0, 0.0, heading, 0.0)) if fresh else state
    estimates = []
    scale = np.array((noise.position, noise.position, noise.heading, noise.articulation))
    for k in range(int(round(duration / period)) + 1):
        if k or not fresh:
            state, _ = integrate(state, speed, 0.0, alpha, beta, period, PARAMS)
        z = state + rng.normal(0.0, 1.0, 4) * scale
        z[2] = wrap_angle(float(z[2]))
        estimates.append(ekf.step(start + k * period, z, speed, 0.0))
    return state, estimates


# -- settings -------------------------------------------------------------------------------
@pytest.mark.parametrize('changes, name', [
    ({'position_std': 0.0}, 'position_std'),
    ({'heading_std': -1.0}, 'heading_std'),
    ({'articulation_std': math.inf}, 'articulation_std'),
    ({'slip_process_noise': math.nan}, 'slip_process_noise'),
    ({'slip_process_noise': -0.1}, 'slip_process_noise'),
    ({'position_std': 'a'}, 'position_std'),
    ({'min_speed': True}, 'min_speed'),
    ({'gate_probability': 0.0}, 'gate_probability'),
    ({'gate_probability': 1.5}, 'gate_probability'),
    ({'change_probability': 0.0}, 'change_probability'),
    ({'change_trigger': -1.0}, 'change_trigger'),
    ({'change_rate': 30.0}, 'change_rate'),  # 30 per second * change_interval 0.04 s > 1
    ({'max_substep': 0.0}, 'max_substep'),
    ({'initial_beta': 2.0}, 'initial_beta'),
    ({'slip_model': 'equal'}, 'slip_model'),
    ({'input_timing': 'later'}, 'input_timing'),
    ({'slip_model': 'tied', 'initial_alpha': 0.01}, 'initial_alpha'),
])
def test_settings_refuse_bad_values_naming_the_field(changes, name):
    with pytest.raises(ValueError, match=name):
        EkfSettings(**changes)


def test_filter_refuses_wrong_argument_types():
    with pytest.raises(ValueError, match='params'):
        SlipEKF(params={'l_f': 0.6})
    with pytest.raises(ValueError, match='settings'):
        SlipEKF(PARAMS, settings={'position_std': 0.02})


def test_gate_threshold_is_the_chi_square_quantile():
    # chi-square with 4 dof: P(X > x) = exp(-x / 2) (1 + x / 2)
    threshold = EkfSettings(gate_probability=0.999).gate_threshold
    assert math.exp(-threshold / 2.0) * (1.0 + threshold / 2.0) == pytest.approx(1e-3)
    assert EkfSettings(gate_probability=1.0).gate_threshold == math.inf


# -- model ----------------------------------------------------------------------------------
def test_process_model_is_the_simulator_model():
    rng = np.random.default_rng(1)
    for state, speed, rate in random_states(rng, 50):
        derivative, _ = derivative_and_jacobian(state, speed, rate, PARAMS)
        expected = state_derivative(state[:4], speed, rate, state[ALPHA], state[BETA], PARAMS)
        np.testing.assert_allclose(derivative[:4], expected, rtol=1e-12, atol=1e-12)
        assert derivative[ALPHA] == derivative[BETA] == 0.0


def test_analytic_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    step = 1e-6
    for state, speed, rate in random_states(rng, 50):
        _, jacobian = derivative_and_jacobian(state, speed, rate, PARAMS)
        numeric = np.empty((6, 6))
        for j in range(6):
            delta = np.zeros(6)
            delta[j] = step
            numeric[:, j] = (derivative_and_jacobian(state + delta, speed, rate, PARAMS)[0]
                             - derivative_and_jacobian(state - delta, speed, rate, PARAMS)[0]
                             ) / (2.0 * step)
        np.testing.assert_allclose(jacobian, numeric, atol=1e-7)


def test_the_yaw_rate_gradient_takes_numpy_scalars_and_floats_mixed_with_arrays():
    on_floats = yaw_rate_gradient(0.1, 2.0, 0.0, 0.01, 0.02, PARAMS)
    scalar = yaw_rate_gradient(np.float64(0.1), 2.0, 0.0, 0.01, 0.02, PARAMS)
    np.testing.assert_array_equal(scalar, on_floats)
    alphas = np.array([0.01, -0.03, 0.05])
    mixed = yaw_rate_gradient(0.1, 2.0, 0.0, alphas, 0.02, PARAMS)
    for index, alpha in enumerate(alphas):
        expected = yaw_rate_gradient(0.1, 2.0, 0.0, float(alpha), 0.02, PARAMS)
        np.testing.assert_allclose([part[index] for part in mixed], expected, rtol=1e-15,
                                   atol=1e-15)
    gammas = np.array([[0.1], [-0.2]])
    grid = yaw_rate_gradient(gammas, 2.0, 0.1, alphas, np.float64(0.02), PARAMS)
    assert all(np.shape(part) == (2, 3) for part in grid)
    np.testing.assert_allclose(
        grid[1][1, 2], yaw_rate_gradient(-0.2, 2.0, 0.1, 0.05, 0.02, PARAMS)[1], rtol=1e-15)


def test_transition_follows_the_simulator_and_its_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    step = 1e-6
    for state, speed, rate in random_states(rng, 20):
        duration = rng.uniform(0.01, 0.5)
        predicted, jacobian = transition(state, duration, speed, rate, PARAMS)
        plant, _ = integrate(state[:4], speed, rate, state[ALPHA], state[BETA], duration, FREE,
                             dt=0.001)
        np.testing.assert_allclose(predicted[:4], plant, atol=1e-7)
        np.testing.assert_array_equal(predicted[4:], state[4:])
        numeric = np.empty((6, 6))
        for j in range(6):
            delta = np.zeros(6)
            delta[j] = step
            numeric[:, j] = (transition(state + delta, duration, speed, rate, PARAMS)[0]
                             - transition(state - delta, duration, speed, rate, PARAMS)[0]
                             ) / (2.0 * step)
        np.testing.assert_allclose(jacobian, numeric, atol=1e-7)


def test_transition_over_zero_time_is_the_identity():
    state = np.array((1.0, 2.0, 0.3, 0.2, 0.01, 0.02))
    predicted, jacobian = transition(state, 0.0, 2.0, 0.3, PARAMS)
    np.testing.assert_array_equal(predicted, state)
    np.testing.assert_array_equal(jacobian, np.eye(6))


def test_residual_wraps_the_heading_only():
    z = np.array((1.0, 2.0, math.pi - 0.01, 0.1))
    predicted = np.array((0.5, 2.5, -math.pi + 0.01, 0.3))
    np.testing.assert_allclose(residual(z, predicted), (0.5, -0.5, -0.02, -0.2), atol=1e-12)


# -- bad input ------------------------------------------------------------------------------
def test_non_finite_input_is_rejected_counted_and_changes_nothing():
    ekf = SlipEKF(PARAMS, EkfSettings())
    assert ekf.step(0.0, [math.nan, 0.0, 0.0, 0.0], 2.0, 0.0) is None
    assert ekf.rejected['non_finite'] == 1 and not ekf.initialised
    first = ekf.step(0.0, [0.0, 0.0, 0.0, 0.0], 2.0, 0.0)
    assert first.accepted
    before = ekf.x, ekf.P
    for z, speed, rate, name in (([0.4, 0.0, math.nan, 0.0], 2.0, 0.0, 'theta'),
                                 ([0.4, 0.0, 0.0, 0.0], math.inf, 0.0, 'speed'),
                                 ([0.4, 0.0, 0.0, 0.0], 2.0, math.nan, 'gamma_rate')):
        estimate = ekf.step(0.2, z, speed, rate)
        assert not estimate.accepted
        assert name in estimate.reason and estimate.reason.startswith('non_finite')
        assert estimate.stamp == 0.0
    assert ekf.rejected['non_finite'] == 4
    estimate = ekf.step(0.2, [0.4, 0.0], 2.0, 0.0)
    assert not estimate.accepted and 'shape' in estimate.reason
    np.testing.assert_array_equal(ekf.x, before[0])
    np.testing.assert_array_equal(ekf.P, before[1])
    assert ekf.stamp == 0.0
    assert ekf.step(0.2, [0.4, 0.0, 0.0, 0.0], 2.0, 0.0).accepted


def test_out_of_order_and_repeated_stamps_are_dropped_and_counted():
    ekf = SlipEKF(PARAMS, EkfSettings())
    straight_run(ekf, 0.02, 2.0)
    before = ekf.x, ekf.P, ekf.stamp
    for stamp in (1.0, before[2]):
        estimate = ekf.step(stamp, before[0][:4], 2.0, 0.0)
        assert not estimate.accepted and estimate.reason.startswith('out_of_order')
    assert ekf.rejected['out_of_order'] == 2
    np.testing.assert_array_equal(ekf.x, before[0])
    np.testing.assert_array_equal(ekf.P, before[1])
    assert ekf.stamp == before[2]


def test_gate_rejects_an_outlier_without_moving_the_slip():
    ekf = SlipEKF(PARAMS, EkfSettings())
    state, estimates = straight_run(ekf, 0.03, 10.0)
    beta = estimates[-1].beta
    outlier = integrate(state, 2.0, 0.0, 0.03, 0.03, 0.2, PARAMS)[0] + (0.0, 1.0, 0.0, 0.0)
    estimate = ekf.step(10.2, outlier, 2.0, 0.0)
    assert not estimate.accepted and estimate.reason.startswith('gate')
    assert estimate.jump is None, 'a lone outlier is no jump of the localisation'
    assert estimate.nis > ekf.settings.gate_threshold
    assert ekf.rejected['gate'] == 1
    assert abs(estimate.beta - beta) < 1e-3
    _, after = straight_run(ekf, 0.03, 4.0, start=10.4,
                            state=integrate(state, 2.0, 0.0, 0.03, 0.03, 0.2, PARAMS)[0], seed=5)
    assert all(item.accepted for item in after)
    assert abs(after[-1].beta - 0.03) < 0.005


def test_persistent_gate_failures_reinitialise_the_pose():
    ekf = SlipEKF(PARAMS, EkfSettings(gate_timeout=1.0))
    state, estimates = straight_run(ekf, 0.03, 6.0)
    jump = np.array((3.0, -2.0, 0.0, 0.0))  # a relocalisation: the pose jumps 3.6 m
    results = []
    for k in range(1, 11):
        state, _ = integrate(state, 2.0, 0.0, 0.03, 0.03, 0.2, PARAMS)
        results.append(ekf.step(6.0 + 0.2 * k, state + jump, 2.0, 0.0))
    assert not results[0].accepted and ekf.rejected['gate'] >= 5
    assert ekf.reinitialised == 1
    assert results[-1].accepted
    np.testing.assert_allclose(ekf.x[:2], (state + jump)[:2], atol=0.05)
    assert abs(results[-1].beta - 0.03) < 0.01


def glitch_run(ekf, glitch_start, glitch_length, size=0.5, duration=8.0, period=0.02, seed=3,
               drift=0.0, slip_after=0.03, fixes=None):
    """
    Drive straight at 2 m/s under beta = alpha = 0.03 at 50 Hz; the fixes jump ``size`` in y.

    :param drift: rate [m/s] at which the jump grows while it lasts
    :param slip_after: the slip (both angles) from ``glitch_start`` on
    :param fixes: a list to append each fix ``z`` to
    :return: ``[(t, true state, estimate, glitched)]``
    """
    rng = np.random.default_rng(seed)
    scale = np.array((0.02, 0.02, 0.005, 0.002))
    state = np.zeros(4)
    rows = []
    for k in range(int(round(duration / period)) + 1):
        t = k * period
        if k:
            slip = 0.03 if t - period < glitch_start - 1e-9 else slip_after
            state, _ = integrate(state, 2.0, 0.0, slip, slip, period, PARAMS)
        z = state + rng.normal(0.0, 1.0, 4) * scale
        glitched = glitch_start - 1e-9 <= t < glitch_start + glitch_length - 1e-9
        if glitched:
            z[1] += size + drift * (t - glitch_start)
        if fixes is not None:
            fixes.append(z)
        rows.append((t, state.copy(), ekf.step(t, z, 2.0, 0.0), glitched))
    return rows


def test_a_glitch_within_gate_timeout_is_gated_out_and_the_true_pose_taken_at_once():
    ekf = SlipEKF(PARAMS, EkfSettings())
    rows = glitch_run(ekf, 4.0, 1.0)
    glitched = [estimate for _, _, estimate, bad in rows if bad]
    assert len(glitched) == 50
    assert not any(estimate.accepted for estimate in glitched)
    after = [estimate for t, _, estimate, _ in rows if t >= 5.0 - 1e-9]
    assert all(estimate.accepted for estimate in after)
    assert ekf.reinitialised == 0 and ekf.reacquired == 0
    # The filtered pose follows the prediction through the glitch.
    worst = max(abs(estimate.state[1] - state[1]) for t, state, estimate, _ in rows if t >= 2.0)
    assert worst < 0.03, f'filtered y off the truth by {worst:.3f} m'


def test_through_a_glitch_the_gated_pose_is_the_fix_less_the_jump_and_shows_a_slip_step():
    # The slip steps 0.03 -> 0.07 rad as a 0.5 m glitch begins: only the fixes show the step.
    ekf = SlipEKF(PARAMS, EkfSettings())
    fixes = []
    rows = glitch_run(ekf, 4.0, 1.0, period=0.05, slip_after=0.07, fixes=fixes)
    glitch = [(state, estimate, z) for (_, state, estimate, bad), z in zip(rows, fixes) if bad]
    assert glitch[0][1].jump is None and len(glitch) == 20
    gated, jumps = [], 0
    for state, estimate, z in glitch:
        assert not estimate.accepted
        if estimate.jump is not None:
            jumps += 1
            assert 'a glitch' in estimate.reason
            np.testing.assert_allclose(estimate.jump, (0.0, 0.5), atol=0.1)
        pose = gated_pose(estimate, z, 2.0, 0.0, PARAMS, ekf.settings)
        gated.append(abs(pose.y - state[1]))
    assert jumps >= 15, f'{jumps} of 20 fixes taken for the glitch'
    assert ekf.rejected['gate'] == 20 and ekf.reinitialised == 0
    # The filter predicts through the glitch on the slip from before: it drifts off.
    state, estimate, _ = glitch[-1]
    assert abs(estimate.state[1] - state[1]) > 0.06
    assert np.mean(gated) < 0.045, f'gated pose off the truth by {np.mean(gated):.3f} m on average'
    assert next(row for row in rows if row[0] >= 5.0 - 1e-9)[2].accepted


def test_a_jump_that_keeps_moving_is_no_glitch_and_the_gated_pose_predicts_through_it():
    # The fixes jump 0.5 m and then run away at 0.5 m/s: soon none fits the jump.
    ekf = SlipEKF(PARAMS, EkfSettings())
    rows = glitch_run(ekf, 4.0, 1.0, period=0.05, drift=0.5)
    glitched = [estimate for _, _, estimate, bad in rows if bad]
    assert glitched[1].jump is not None
    assert all(estimate.jump is None and not estimate.accepted for estimate in glitched[-10:])


def test_after_a_glitch_past_gate_timeout_the_track_from_before_is_taken_back():
    ekf = SlipEKF(PARAMS, EkfSettings(gate_timeout=0.5))
    rows = glitch_run(ekf, 4.0, 1.0)
    assert ekf.reinitialised == 1, 're-initialised onto the glitch once, after gate_timeout'
    first_true = next(estimate for t, _, estimate, _ in rows if t >= 5.0 - 1e-9)
    assert first_true.accepted and first_true.reacquired == 1
    for t, state, estimate, _ in rows:
        if t >= 5.0 - 1e-9:
            assert estimate.accepted
            assert abs(estimate.state[1] - state[1]) < 0.03, t
    assert abs(rows[-1][2].beta - 0.03) < 0.01


def test_a_jump_that_stays_is_followed_and_the_track_from_before_dropped():
    ekf = SlipEKF(PARAMS, EkfSettings(gate_timeout=0.5))
    rows = glitch_run(ekf, 4.0, 100.0)
    assert ekf.reinitialised == 1 and ekf.reacquired == 0
    assert all(estimate.accepted for t, _, estimate, _ in rows if t >= 4.6)
    np.testing.assert_allclose(rows[-1][2].state[1], rows[-1][1][1] + 0.5, atol=0.03)


def test_filtered_pose_is_the_pose_block_of_the_estimate_and_the_yaw_rate_of_eq_14():
    ekf = SlipEKF(PARAMS, EkfSettings())
    gamma, rate = 0.2, 0.1
    state = np.array((1.0, 2.0, 0.3, gamma))
    for k in range(30):
        state, _ = integrate(state, 2.0, rate, 0.02, 0.04, 0.1, FREE)
        estimate = ekf.step(0.1 * k, state, 2.0, rate)
    pose = filtered_pose(estimate, 2.0, rate, PARAMS)
    assert (pose.stamp, pose.x, pose.y, pose.yaw) == (estimate.stamp, *estimate.state[:3])
    np.testing.assert_array_equal(pose.covariance, estimate.state_covariance[:3, :3])
    assert np.all(np.linalg.eigvalsh(pose.covariance) > 0.0)
    assert pose.speed == 2.0 and pose.accepted
    # The yaw rate is the heading's rate of change under the filter's own model.
    step = 1e-4
    ahead, _ = transition(estimate.state, step, 2.0, rate, PARAMS)
    assert pose.yaw_rate == pytest.approx((ahead[THETA] - estimate.state[THETA]) / step,
                                          abs=1e-5)
    assert abs(pose.yaw_rate) > 0.1


def test_a_long_gap_reinitialises_the_pose_and_keeps_the_slip():
    ekf = SlipEKF(PARAMS, EkfSettings(max_interval=1.0))
    state, _ = straight_run(ekf, 0.03, 6.0)
    beta = ekf.x[BETA]
    state, _ = integrate(state, 2.0, 0.0, 0.03, 0.03, 5.0, PARAMS)
    estimate = ekf.step(11.0, state, 2.0, 0.0)
    assert estimate.accepted and estimate.reinitialised == 1
    assert estimate.beta == beta
    np.testing.assert_allclose(ekf.x[:4], state)


# -- observability --------------------------------------------------------------------------
def test_slip_is_frozen_below_min_speed_without_drift_or_covariance_collapse():
    ekf = SlipEKF(PARAMS, EkfSettings(min_speed=0.1))
    state, estimates = straight_run(ekf, 0.03, 6.0)
    _, stopped = straight_run(ekf, 0.03, 20.0, speed=0.0, start=6.2, state=state, seed=9)
    assert all(item.frozen and item.accepted for item in stopped)
    for item in stopped[1:]:
        assert item.alpha == stopped[0].alpha and item.beta == stopped[0].beta
        np.testing.assert_allclose(item.covariance, stopped[0].covariance, rtol=1e-9,
                                   atol=1e-15)
    # The pose is still tracked while stopped.
    np.testing.assert_allclose(ekf.x[:2], state[:2], atol=0.03)
    assert abs(stopped[-1].beta - 0.03) < 0.005
    _, moving = straight_run(ekf, 0.03, 4.0, start=26.4, state=state, seed=10)
    assert not moving[-1].frozen and abs(moving[-1].beta - 0.03) < 0.005


def test_beta_needs_the_heading_on_a_straight_line():
    measured = SlipEKF(PARAMS, EkfSettings(change_rate=0.0))
    blind = SlipEKF(PARAMS, EkfSettings(change_rate=0.0, heading_std=10.0))
    _, with_heading = straight_run(measured, 0.03, 10.0)
    _, without = straight_run(blind, 0.03, 10.0, noise=Noise(heading=10.0))
    initial = EkfSettings().initial_slip_std
    print(f'\nstraight line, 10 s: sigma_beta {with_heading[-1].std[1]:.4f} rad with the '
          f'heading measured, {without[-1].std[1]:.4f} rad without (initial {initial} rad)')
    assert with_heading[-1].std[1] < 0.005
    assert abs(with_heading[-1].beta - 0.03) < 0.005
    assert without[-1].std[1] > 0.5 * initial


def test_heading_crossing_pi_does_not_upset_the_filter():
    ekf = SlipEKF(PARAMS, EkfSettings())
    # Heading pi - 0.02 with beta = 0.03: the course crosses pi, measurements wrap.
    _, estimates = straight_run(ekf, 0.03, 10.0, heading=math.pi - 0.02)
    assert all(item.accepted for item in estimates)
    late = np.array([item.beta for item in estimates if item.stamp >= 5.0])
    assert np.max(np.abs(late - 0.03)) < 0.005


# -- timing ---------------------------------------------------------------------------------
@pytest.mark.parametrize('timing', ['interval_end', 'interval_start'])
def test_predicts_to_each_irregular_stamp_with_the_held_inputs(timing):
    rng = np.random.default_rng(4)
    settings = EkfSettings(input_timing=timing, initial_alpha=0.02, initial_beta=0.02,
                           change_rate=0.0)
    ekf = SlipEKF(PARAMS, settings)
    wrong = SlipEKF(PARAMS, settings)
    state = np.array((0.0, 0.0, 0.0, 0.0))
    stamps = np.cumsum(rng.uniform(0.01, 0.3, 60))
    rates = rng.uniform(-0.4, 0.4, stamps.size + 1)
    ekf.step(0.0, state, 2.0, rates[0])
    wrong.step(0.0, state, 2.0, rates[1] if timing == 'interval_end' else rates[0])
    nis, nis_wrong, previous = [], [], 0.0
    for k, stamp in enumerate(stamps):
        # rates[k] is held over (previous, stamp].
        state, _ = integrate(state, 2.0, rates[k], 0.02, 0.02, stamp - previous, FREE)
        reported = rates[k] if timing == 'interval_end' else rates[k + 1]
        mismatched = rates[k + 1] if timing == 'interval_end' else rates[k]
        nis.append(ekf.step(stamp, state, 2.0, reported).nis)
        nis_wrong.append(wrong.step(stamp, state, 2.0, mismatched).nis)
        previous = stamp
    print(f'\n{timing}: mean NIS {np.mean(nis):.2e} with the inputs of the interval, '
          f'{np.mean(nis_wrong):.2e} with those of the neighbouring one')
    assert np.max(nis) < 1e-2
    assert np.mean(nis_wrong) > 100.0 * np.mean(nis)


# -- slip models ----------------------------------------------------------------------------
def test_tied_model_keeps_alpha_equal_to_beta():
    ekf = SlipEKF(PARAMS, EkfSettings(slip_model='tied'))
    run = circle_run(duration=30.0, settings=ekf.settings, seed=3)
    np.testing.assert_array_equal(run.alpha_hat, run.beta_hat)
    np.testing.assert_allclose(run.alpha_std, run.beta_std)


def test_independent_model_separates_alpha_from_beta():
    run = circle_run(duration=60.0, alpha_ratio=0.5, seed=2)
    found = metrics(run)
    print(f'\nalpha = beta / 2, 5 Hz: RMS steady beta {found.rms_beta_steady:.4f}, alpha '
          f'{found.rms_alpha_steady:.4f} rad')
    assert found.rms_beta_steady <= 0.005 and found.rms_alpha_steady <= 0.005


def test_reset_and_new_settings():
    ekf = SlipEKF(PARAMS, EkfSettings())
    state, estimates = straight_run(ekf, 0.03, 4.0)
    x, covariance = ekf.x, ekf.P
    ekf.update_settings(EkfSettings(position_std=0.05))
    np.testing.assert_array_equal(ekf.x, x)
    np.testing.assert_array_equal(ekf.P, covariance)
    ekf.step(5.0, [math.nan] * 4, 2.0, 0.0)
    ekf.reset()
    assert not ekf.initialised and ekf.rejected['non_finite'] == 0
    assert ekf.estimate() is None
    first = ekf.step(10.0, state, 2.0, 0.0)
    assert first.accepted and first.beta == 0.0 and first.alpha == 0.0
    assert first.std == pytest.approx((0.05, 0.05))
    ekf.reset(z=state, stamp=20.0, alpha=0.01, beta=0.02)
    assert ekf.stamp == 20.0 and (ekf.x[ALPHA], ekf.x[BETA]) == (0.01, 0.02)
    np.testing.assert_allclose(ekf.P[SLIP, SLIP], np.eye(2) * 0.05 ** 2)
    with pytest.raises(ValueError, match='stamp'):
        ekf.reset(z=state)


@pytest.mark.parametrize('kwargs, match', [
    ({'alpha': math.nan}, 'alpha'), ({'beta': math.inf}, 'beta'), ({'beta': 2.0}, 'beta'),
    ({'z': [0.0, 0.0, math.nan, 0.0], 'stamp': 9.0}, 'z'), ({'z': [0.0] * 4}, 'stamp'),
])
def test_a_refused_reset_leaves_the_filter_as_it_was(kwargs, match):
    ekf = SlipEKF(PARAMS, EkfSettings())
    straight_run(ekf, 0.03, 4.0)
    ekf.step(5.0, [math.nan] * 4, 2.0, 0.0)
    x, covariance, stamp, rejected = ekf.x, ekf.P, ekf.stamp, dict(ekf.rejected)
    with pytest.raises(ValueError, match=match):
        ekf.reset(**kwargs)
    np.testing.assert_array_equal(ekf.x, x)
    np.testing.assert_array_equal(ekf.P, covariance)
    assert ekf.stamp == stamp and dict(ekf.rejected) == rejected


# -- accuracy on the paper's scenario -------------------------------------------------------
def _report(label, found):
    settle = [round(s, 2) for s in found.settle]
    print(f'\n{label}: RMS beta t >= 5 s {found.rms_beta:.4f} rad, steady '
          f'{found.rms_beta_steady:.4f} rad; settle per step {settle} s; 3 sigma coverage '
          f'{found.coverage:.3f} (steady {found.coverage_steady:.3f}), alpha '
          f'{found.coverage_alpha:.3f}; fused {found.accepted:.3f}')


@pytest.mark.parametrize('period', [0.2, 0.02])
def test_constant_slip_accuracy_and_consistency(period):
    run = circle_run(measurement_period=period, duration=30.0, schedule=([0.0], [0.03]),
                     jitter=0.2 if period < 0.2 else 0.0, seed=11)
    found = metrics(run)
    _report(f'constant slip 0.03 rad, {1.0 / period:.0f} Hz', found)
    assert found.rms_beta <= 0.005
    assert found.coverage >= 0.95 and found.coverage_alpha >= 0.95
    assert found.accepted >= 0.99


def test_slip_steps_at_the_real_time_rate_meet_every_target():
    run = circle_run(measurement_period=0.02, jitter=0.2, seed=1)
    found = metrics(run)
    _report('slip steps every 20 s, 50 Hz (20 % jitter), seed 1', found)
    assert len(found.settle) == 4
    assert found.rms_beta_steady <= 0.005
    assert max(found.settle) <= 2.0
    assert found.coverage >= 0.95


def test_paper_schedule_at_the_real_time_rate_meets_every_target():
    run = circle_run(measurement_period=0.02, jitter=0.2, schedule=PAPER_SCHEDULE,
                     duration=400.0, seed=1)
    found = metrics(run)
    _report('paper schedule (Fig. 7), 50 Hz (20 % jitter), seed 1', found)
    assert len(found.settle) == 7
    assert found.rms_beta <= 0.005 and found.rms_beta_steady <= 0.005
    assert max(found.settle) <= 2.0
    assert found.coverage >= 0.95 and found.coverage_alpha >= 0.95


def test_slip_steps_at_the_lockstep_rate_steady_accuracy():
    run = circle_run(measurement_period=0.2, seed=1)
    found = metrics(run)
    _report('slip steps every 20 s, 5 Hz (lockstep), seed 1', found)
    assert found.rms_beta_steady <= 0.005
    # Regression bound, not the target (see the xfail test below): every step is found.
    assert max(found.settle) <= 8.0
    assert found.coverage_steady >= 0.95


@pytest.mark.xfail(strict=True, reason='not met at 5 Hz with 0.02 m position noise: the '
                   'position track carries too little information in 2 s (even a filter '
                   'told the true step instants settles only about half the steps in 2 s; '
                   'see the ekf benchmark); met at 50 Hz')
def test_slip_steps_at_the_lockstep_rate_meet_the_recovery_targets():
    found = metrics(circle_run(measurement_period=0.2, seed=1))
    assert max(found.settle) <= 2.0 and found.coverage >= 0.95


def test_notify_change_widens_the_slip_covariance_now():
    ekf = SlipEKF(PARAMS, EkfSettings())
    ekf.notify_change()  # before the first measurement: nothing to widen
    assert not ekf.initialised
    straight_run(ekf, 0.03, 6.0)
    before = ekf.P
    ekf.notify_change()
    np.testing.assert_allclose(ekf.P[SLIP, SLIP] - before[SLIP, SLIP], np.eye(2) * 0.05 ** 2)
    np.testing.assert_array_equal(ekf.P[:4, :4], before[:4, :4])
    assert ekf.hypotheses == 0


def run_straight(ekf, schedule, duration, period=0.02, seed=0):
    """Drive straight at 2 m/s under ``schedule(t) -> beta`` (alpha = beta); yield each step."""
    rng = np.random.default_rng(seed)
    state = np.zeros(4)
    scale = np.array((0.02, 0.02, 0.005, 0.002))
    for k in range(int(round(duration / period)) + 1):
        if k:
            beta = schedule((k - 0.5) * period)
            state, _ = integrate(state, 2.0, 0.0, beta, beta, period, PARAMS)
        z = state + rng.normal(0.0, 1.0, 4) * scale
        estimate = ekf.step(k * period, z, 2.0, 0.0)
        yield k * period, estimate


def test_a_new_change_less_probable_than_not_leaves_the_estimate_on_the_main_filter():
    ekf = SlipEKF(PARAMS, EkfSettings(initial_alpha=0.03, initial_beta=0.03))
    checked, spread = 0, []
    for stamp, estimate in run_straight(ekf, lambda t: 0.03, 30.0, seed=3):
        # Before any take-over there are no alternative onsets, only new-change hypotheses.
        if stamp < 5.0 or estimate.changes or estimate.change_probability >= 0.5:
            continue
        checked += 1
        assert estimate.beta == pytest.approx(ekf.x[BETA], abs=1e-12)
        assert estimate.alpha == pytest.approx(ekf.x[ALPHA], abs=1e-12)
        assert estimate.covariance[1, 1] >= ekf.P[BETA, BETA]
        spread.append(math.sqrt(estimate.covariance[1, 1] - ekf.P[BETA, BETA]))
    assert checked > 1000
    # The covariance still carries the new-change hypotheses (the 3 sigma bound covers them).
    assert max(spread) > 0.002


def test_take_over_keeps_the_other_onsets_and_converges_as_if_told_the_onset():
    def slip(t):
        return 0.01 if t < 6.0 else 0.06

    settled = 0
    for seed in range(10):
        ekf = SlipEKF(PARAMS, EkfSettings(initial_alpha=0.01, initial_beta=0.01))
        told = SlipEKF(PARAMS, EkfSettings(initial_alpha=0.01, initial_beta=0.01,
                                           change_rate=0.0))
        errors, told_errors, taken, rows = [], [], None, 0
        for (stamp, estimate), (_, reference) in zip(run_straight(ekf, slip, 12.0, seed=seed),
                                                     run_straight(told, slip, 12.0, seed=seed)):
            if abs(stamp - 6.0) < 0.01:
                told.notify_change()
            if estimate.changes and taken is None:
                taken, rows = stamp, ekf.hypotheses
            if stamp >= 6.0:
                errors.append(abs(estimate.beta - 0.06))
                told_errors.append(abs(reference.beta - 0.06))
        assert ekf.changes == 1 and 6.0 < taken < 7.0
        # The other onsets stay (besides the one new hypothesis started at the take-over).
        assert rows >= 3
        # From 1.5 s after the step on: near the filter told the onset, mostly in the band.
        late, told_late = max(errors[75:]), max(told_errors[75:])
        assert late <= told_late + 0.003
        settled += late <= 0.005
    assert settled >= 9


def test_keeping_the_other_onsets_bounds_the_worst_recovery_on_the_paper_schedule():
    # Seed 2 has the slowest step of the benchmark's paper cases (2.47 s); taking over the
    # most probable onset alone, without the alternatives, left it at 3.5 s.
    run = circle_run(measurement_period=0.02, jitter=0.2, schedule=PAPER_SCHEDULE,
                     duration=400.0, seed=2)
    found = metrics(run)
    _report('paper schedule (Fig. 7), 50 Hz (20 % jitter), seed 2', found)
    assert max(found.settle) <= 2.5
    assert sum(settle <= 2.0 for settle in found.settle) >= 5


def test_new_prior_applies_to_the_running_hypotheses():
    def probabilities(rate):
        ekf = SlipEKF(PARAMS, EkfSettings(initial_alpha=0.03, initial_beta=0.03))
        found = []
        for stamp, estimate in run_straight(ekf, lambda t: 0.03, 6.0, seed=5):
            if abs(stamp - 5.0) < 0.01:
                ekf.update_settings(EkfSettings(initial_alpha=0.03, initial_beta=0.03,
                                                change_rate=rate))
                found.append(ekf.estimate().change_probability)
        return found[0], ekf

    low, _ = probabilities(EkfSettings().change_rate)
    high, _ = probabilities(1.0)
    assert high > 10.0 * low
    _, switched_off = probabilities(0.0)
    assert switched_off.hypotheses == 0


def test_the_prior_of_a_hypothesis_follows_the_time_it_covers():
    # At 5 Hz a hypothesis starts at every measurement whether change_interval is 0.04 s or
    # 0.2 s; each covers the 0.2 s since the previous one, so both filters are the same.
    def run(interval):
        ekf = SlipEKF(PARAMS, EkfSettings(initial_alpha=0.01, initial_beta=0.01,
                                          change_interval=interval))
        return ekf, [estimate.beta for _, estimate in run_straight(
            ekf, lambda t: 0.01 if t < 6.0 else 0.05, 12.0, period=0.2, seed=6)]

    fine, betas = run(0.04)
    coarse, reference = run(0.2)
    np.testing.assert_allclose(betas, reference, rtol=0.0, atol=1e-12)
    assert fine.changes == coarse.changes == 1
    # At 50 Hz with change_interval 0.04 s each covers 0.04 s: prior odds exp(rate 0.04) - 1.
    settings = EkfSettings(initial_alpha=0.01, initial_beta=0.01)
    ekf = SlipEKF(PARAMS, settings)
    inserted = 0
    for stamp, _ in run_straight(ekf, lambda t: 0.01, 1.0, seed=6):
        bank = ekf._bank
        newest = bank.last - 1
        if len(bank) > 1 and bank.starts[newest] == stamp:
            inserted += 1
            assert bank.spans[newest] == pytest.approx(0.04, abs=1e-9)
            assert bank.log_odds[newest] == pytest.approx(
                math.log(math.expm1(settings.change_rate * 0.04)), abs=1e-12)
    assert inserted >= 20 and ekf.hypotheses == pytest.approx(25, abs=1)
    # A change of the rate there and back restores every running hypothesis's odds.
    before = ekf._bank.log_odds[ekf._bank.rows()].copy()
    ekf.update_settings(EkfSettings(initial_alpha=0.01, initial_beta=0.01, change_rate=0.5))
    changed = ekf._bank.log_odds[ekf._bank.rows()].copy()
    ekf.update_settings(settings)
    np.testing.assert_allclose(ekf._bank.log_odds[ekf._bank.rows()], before, rtol=0.0,
                               atol=1e-9)
    np.testing.assert_allclose(changed - before, math.log(math.expm1(0.5 * 0.04))
                               - math.log(math.expm1(settings.change_rate * 0.04)), atol=1e-9)


def test_alternative_onsets_outlive_the_new_changes_of_their_time():
    ekf = SlipEKF(PARAMS, EkfSettings(initial_alpha=0.01, initial_beta=0.01))
    window = EkfSettings().change_window
    oldest_alternative = 0.0
    for stamp, estimate in run_straight(ekf, lambda t: 0.01 if t < 6.0 else 0.06, 14.0, seed=2):
        bank = ekf._bank
        rows = bank.rows()
        ages = stamp - bank.starts[rows]
        fresh = bank.fresh[rows]
        assert np.all(ages[fresh] <= window + 1e-6)
        assert np.all(ages[~fresh] <= 2.0 * window + 1e-6)
        if np.any(~fresh):
            oldest_alternative = max(oldest_alternative, float(ages[~fresh].max()))
    assert ekf.changes == 1
    assert oldest_alternative > 1.9 * window


def test_tied_model_refuses_a_reset_with_alpha_apart_from_beta():
    ekf = SlipEKF(PARAMS, EkfSettings(slip_model='tied'))
    with pytest.raises(ValueError, match='alpha'):
        ekf.reset(z=[0.0, 0.0, 0.0, 0.0], stamp=1.0, alpha=0.04, beta=0.0)
    ekf.reset(z=[0.0, 0.0, 0.0, 0.0], stamp=1.0, alpha=0.02, beta=0.02)
    assert ekf.x[ALPHA] == ekf.x[BETA] == 0.02


def test_switching_to_the_tied_model_ties_the_running_filter():
    ekf = SlipEKF(PARAMS, EkfSettings())
    list(run_straight(ekf, lambda t: 0.03, 3.0, seed=1))
    ekf.update_settings(EkfSettings(slip_model='tied'))
    assert ekf.x[ALPHA] == ekf.x[BETA] and ekf.hypotheses == 0
    np.testing.assert_allclose(ekf.P[ALPHA], ekf.P[BETA])


# -- the vectorised bank of change hypotheses -----------------------------------------------
def test_batched_transition_equals_the_transition_of_each_state():
    rng = np.random.default_rng(12)
    for count, duration, max_substep in ((1, 0.2, 0.1), (7, 0.02, 0.1), (11, 0.73, 0.1),
                                         (4, 0.0, 0.1), (3, 0.5, 0.5)):
        states = np.array([state for state, _, _ in random_states(rng, count)])
        speed, rate = rng.uniform(-2.5, 2.5), rng.uniform(-0.5, 0.5)
        batch, jacobians = transition_batch(states, duration, speed, rate, PARAMS, max_substep)
        for index, state in enumerate(states):
            single, jacobian = transition(state, duration, speed, rate, PARAMS, max_substep)
            np.testing.assert_allclose(batch[index], single, rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(jacobians[index], jacobian, rtol=0.0, atol=1e-12)


def slip_step_measurements(seed, period=0.2, duration=24.0, jitter=0.0, timing='interval_end'):
    """
    Yield ``(stamp, z, speed, rate)`` on the paper's circle with slip steps and outliers.

    The slip steps from 0.01 to 0.06 rad at 6 s and to 0.02 rad at 15 s, the vehicle stops
    (v = 0, slip frozen) between 10 s and 11 s; a position error of 0.12 m at 6.6 s passes the
    gate of some hypotheses and not of others, one of 1 m at 20 s fails every gate: every path
    of the bank (new hypotheses, take-over, clearing, partial and full gating) is taken. The
    inputs reported follow ``timing`` (:class:`EkfSettings`' ``input_timing``).
    """
    rng = np.random.default_rng(seed)
    gamma = float(steady_articulation(0.1, 0.01, 0.01, PARAMS))
    state = np.array((0.0, 0.0, 0.0, gamma))
    scale = np.array((0.02, 0.02, 0.005, 0.002))

    def inputs(t):
        return (0.0 if 10.0 <= t < 11.0 else 2.0), 0.05 * math.sin(0.3 * t)

    stamp, previous, reported = 0.0, 0.0, inputs(0.0)
    while stamp <= duration:
        slip = 0.01 if stamp < 6.0 else (0.06 if stamp < 15.0 else 0.02)
        held = inputs(stamp) if timing == 'interval_end' else reported
        state, _ = integrate(state, *held, slip, slip, stamp - previous, FREE)
        z = state + rng.normal(0.0, 1.0, 4) * scale
        for when, offset in ((6.6, 0.12), (20.0, 1.0)):
            if abs(stamp - when) < 0.5 * period:
                z[0 if when < 10.0 else 1] += offset
        z[2] = wrap_angle(float(z[2]))
        reported = inputs(stamp)
        yield (stamp, z) + reported
        previous = stamp
        stamp += period * (1.0 + jitter * rng.uniform(-1.0, 1.0))


@pytest.mark.parametrize('settings, period, jitter', [
    (EkfSettings(), 0.2, 0.0),
    (EkfSettings(slip_model='tied'), 0.2, 0.0),
    (EkfSettings(input_timing='interval_start'), 0.05, 0.2),
    # about 30 hypotheses at once: the bank's storage grows
    (EkfSettings(change_interval=0.05, change_window=1.5), 0.05, 0.0),
])
def test_vectorised_bank_equals_one_filterpy_filter_per_hypothesis(settings, period, jitter):
    vectorised = SlipEKF(PARAMS, settings)
    reference = SlipEKF(PARAMS, settings, bank='filters')
    hypotheses = []
    for stamp, z, speed, rate in slip_step_measurements(5, period, jitter=jitter,
                                                        timing=settings.input_timing):
        fast = vectorised.step(stamp, z, speed, rate)
        slow = reference.step(stamp, z, speed, rate)
        assert (fast.accepted, fast.frozen, fast.changes) == \
            (slow.accepted, slow.frozen, slow.changes)
        assert vectorised.hypotheses == reference.hypotheses
        hypotheses.append(vectorised.hypotheses)
        assert fast.change_probability == pytest.approx(slow.change_probability, abs=1e-9)
        for name in ('alpha', 'beta', 'nis'):
            assert getattr(fast, name) == pytest.approx(getattr(slow, name), abs=1e-9,
                                                        nan_ok=True)
        np.testing.assert_allclose(fast.state, slow.state, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(fast.state_covariance, slow.state_covariance, rtol=0.0,
                                   atol=1e-12)
        np.testing.assert_allclose(vectorised.P, reference.P, rtol=0.0, atol=1e-12)
    # The run exercised the bank: it filled, took steps over and was cleared while stopped.
    assert vectorised.changes >= 2 and max(hypotheses) >= 10 and 0 in hypotheses[1:]
    assert vectorised.rejected['gate'] >= 1


BANK_ROWS = ('starts', 'states', 'covariances', 'log_odds', 'fresh', 'spans')


def assert_same_bank(lazy, always):
    """Assert that two filters' banks hold the same hypotheses (onsets, states, odds)."""
    lazy_bank, always_bank = lazy._bank, always._bank
    assert len(lazy_bank) == len(always_bank)
    for name in BANK_ROWS:
        np.testing.assert_allclose(getattr(lazy_bank, name)[lazy_bank.rows()],
                                   getattr(always_bank, name)[always_bank.rows()], rtol=0.0,
                                   atol=1e-9, err_msg=name)


@pytest.mark.parametrize('period, jitter', [(0.2, 0.0), (0.02, 0.2)])
def test_the_triggered_bank_starts_as_the_bank_that_always_runs_and_ends_in_its_state(
        period, jitter):
    # The paper's first slip step (0.01 -> 0.03 rad at 50 s): the lazy bank runs the main
    # filter alone most of the time, and when its detector fires it rebuilds the bank from the
    # buffered window: the hypotheses of the bank that never stopped, to rounding.
    calls = circle_run_calls(period, jitter)
    always = SlipEKF(PARAMS, EkfSettings())
    lazy = SlipEKF(PARAMS, EkfSettings(change_trigger=2.0))
    triggers, dormant = 0, 0
    for call in calls:
        before = lazy.hypotheses
        expected, found = always.step(*call), lazy.step(*call)
        if lazy.hypotheses and not before:
            triggers += 1
            assert_same_bank(lazy, always)
            assert (found.beta, found.alpha, found.changes) == pytest.approx(
                (expected.beta, expected.alpha, expected.changes), abs=1e-9)
            np.testing.assert_allclose(found.state_covariance, expected.state_covariance,
                                       rtol=0.0, atol=1e-12)
        dormant += not lazy.hypotheses
        if not lazy.hypotheses:
            # Alone, the main filter is the one the bank runs with, and so its mean.
            np.testing.assert_allclose(lazy.x, always.x, rtol=0.0, atol=1e-9)
            assert found.beta == pytest.approx(always.x[BETA], abs=1e-9)
    assert triggers >= 1 and dormant > 0.5 * len(calls)
    # The step was taken over at the same step: the main filters agree after it settled.
    assert lazy.changes == always.changes >= 1
    np.testing.assert_allclose(lazy.x, always.x, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(lazy.P, always.P, rtol=0.0, atol=1e-12)


def circle_run_calls(period, jitter, duration=60.0, seed=1):
    """Return the ``(stamp, z, speed, gamma_rate)`` of the paper schedule's first 60 s."""
    calls = []

    class Recorder(SlipEKF):

        def step(self, *arguments):
            calls.append(arguments)
            return super().step(*arguments)

    circle_run(measurement_period=period, duration=duration, seed=seed, jitter=jitter,
               schedule=PAPER_SCHEDULE, settings=EkfSettings(change_rate=0.0),
               estimator=lambda params, settings, _: Recorder(params, settings))
    return calls


def test_the_change_trigger_fires_on_a_biased_innovation_and_not_on_a_small_one():
    trigger = ChangeTrigger(2.0)
    covariance = np.diag([0.0004, 0.0004, 0.0001, 0.0001])
    # Driving along x (course 0): an innovation of +1 sigma in y is +1 sigma across the course.
    across = np.array((0.0, 0.02, 0.0, 0.0))
    fired = [trigger.detect(across, covariance, 0.0, 0.2) for _ in range(40)]
    # The sum grows by sqrt(dt) - DRIFT dt a step: it fires once that passes the bound.
    assert fired.index(True) + 1 == math.ceil(2.0 / (math.sqrt(0.2) - DRIFT * 0.2))
    # Heading innovations of either sign count as well; white-noise sized ones below the drift
    # do not add up.
    for innovation, expected in (((0.0, 0.0, -0.02, 0.0), True), ((0.0, 0.0, 0.0, 0.0), False),
                                 ((0.0, 0.002, 0.001, 0.0), False)):
        trigger.restart()
        found = [trigger.detect(np.array(innovation), covariance, 0.0, 0.02)
                 for _ in range(500)]
        assert any(found) == expected
    # Along the course, the innovation is no slip: it never fires.
    trigger.restart()
    along = np.array((0.04, 0.0, 0.0, 0.0))
    assert not any(trigger.detect(along, covariance, 0.0, 0.2) for _ in range(100))


def test_the_change_trigger_buffers_the_last_change_window():
    trigger = ChangeTrigger(2.0)
    for k in range(30):
        trigger.record(0.2 * k, 0.2, np.zeros(4), (2.0, 0.0), np.zeros(6), np.eye(6), None, 2.0)
    stamps = [entry[0] for entry in trigger.window()]
    assert stamps[0] == pytest.approx(5.8 - 2.0) and stamps[-1] == pytest.approx(5.8)
    assert len(stamps) == 11
    trigger.clear()
    assert trigger.window() == [] and trigger.sums == [0.0] * 4


def test_the_triggered_bank_stops_when_quiet_and_follows_a_change_of_settings():
    ekf = SlipEKF(PARAMS, EkfSettings(change_trigger=2.0))
    counts = [ekf.hypotheses for _, _ in run_straight(ekf, lambda t: 0.01 if t < 10.0 else 0.05,
                                                      20.0)]
    # Idle before the step, running after it, idle again once the step is taken over.
    assert max(counts[:400]) == 0 and max(counts[500:700]) > 0 and counts[-1] == 0
    assert ekf.changes >= 1
    assert abs(ekf.x[BETA] - 0.05) < 0.01
    # change_trigger 0: the bank that runs at every step again; back on, it stops at once.
    ekf.update_settings(EkfSettings())
    ekf.reset()
    for _, estimate in run_straight(ekf, lambda t: 0.05, 1.0, seed=1):
        assert estimate.accepted
    assert ekf.hypotheses > 0
    ekf.update_settings(EkfSettings(change_trigger=2.0))
    assert ekf.hypotheses == 0 and ekf.estimate().beta == ekf.x[BETA]


def test_the_imm_reference_of_the_ekf_benchmark_follows_a_slip_step():
    # filterpy's IMMEstimator (steady and jump model), which the ekf benchmark measures the
    # bank against: on the paper's first step (0.01 -> 0.03 rad at 50 s) it settles and holds.
    run = circle_run(measurement_period=0.2, duration=60.0, schedule=PAPER_SCHEDULE,
                     estimator=ImmSlipEstimator)
    found = metrics(run)
    assert found.settle[0] < 4.0
    assert found.rms_beta_steady < 0.005 and found.coverage > 0.95
    assert run.main_state.shape == (6,) and np.all(np.isfinite(run.main_covariance))


def test_unknown_bank_is_refused():
    with pytest.raises(ValueError, match='bank'):
        SlipEKF(PARAMS, EkfSettings(), bank='loop')


def test_the_seeds_benchmark_sorts_each_step_by_its_size():
    by_size, rms, coverage = settle_by_size(seeds=(3,), measurement_period=0.1, jitter=0.1)
    assert sorted(by_size) == [0.02, 0.04, 0.06]
    assert [by_size[size].size for size in (0.02, 0.04, 0.06)] == [3, 2, 2]
    found = metrics(circle_run(measurement_period=0.1, jitter=0.1, schedule=PAPER_SCHEDULE,
                               duration=400.0, seed=3))
    # The paper's steps: 0.02, 0.04, 0.04, 0.02, 0.06, 0.06, 0.02 rad.
    order = [0.02, 0.04, 0.04, 0.02, 0.06, 0.06, 0.02]
    for size in (0.02, 0.04, 0.06):
        expected = [s for s, step in zip(found.settle, order) if step == size]
        np.testing.assert_array_equal(by_size[size], expected)
    assert rms[0] == found.rms_beta and coverage[0] == found.coverage


# The cases of test/data/ekf_f320d49.npz: the ekf benchmark's circle under slip steps, as
# SlipEKF computed it at commit f320d49 (before its main filter skipped filterpy's copies).
RECORDED_CASES = {
    'paper_5hz': {'measurement_period': 0.2, 'duration': 60.0, 'schedule': PAPER_SCHEDULE},
    'random_50hz_jitter': {'measurement_period': 0.02, 'duration': 10.0, 'jitter': 0.2,
                           'seed': 2},
    'tied_5hz': {'measurement_period': 0.2, 'duration': 30.0, 'seed': 3,
                 'settings': EkfSettings(slip_model='tied')},
    'half_alpha_5hz': {'measurement_period': 0.2, 'duration': 30.0, 'seed': 4,
                       'alpha_ratio': 0.5},
    'filters_5hz': {'measurement_period': 0.2, 'duration': 20.0, 'seed': 5, 'bank': 'filters'},
    'start_5hz': {'measurement_period': 0.2, 'duration': 20.0, 'seed': 6,
                  'settings': EkfSettings(input_timing='interval_start')},
}
RECORDED_FIELDS = ('alpha_hat', 'beta_hat', 'alpha_std', 'beta_std', 'accepted', 'main_state',
                   'main_covariance')


@pytest.mark.parametrize('case', sorted(RECORDED_CASES))
def test_slip_ekf_reproduces_its_recorded_output_of_commit_f320d49(case):
    """The same estimates, bit for bit on the recording machine (1e-12 for other BLAS builds)."""
    recorded = np.load(Path(__file__).parent / 'data' / 'ekf_f320d49.npz')
    run = circle_run(**RECORDED_CASES[case])
    for name in RECORDED_FIELDS:
        np.testing.assert_allclose(getattr(run, name), recorded[f'{case}.{name}'], rtol=0.0,
                                   atol=1e-12, err_msg=f'{case}.{name}')
