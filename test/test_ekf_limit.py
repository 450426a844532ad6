"""Tests of the Bayes bound on step recovery (lhd_smpc.tools.benchmarks.ekf_limit), without ROS."""

import math

from lhd_smpc.tools.benchmarks.ekf_limit import Prior, settle_fraction, slope_estimates
import numpy as np
import pytest

SPEED, SIGMA, JUMP, RATE = 2.0, 0.02, 0.05, 0.02


def brute_force(t, y, prior, grid, onset=None):
    """Compute the same posterior mean by one explicit regression per onset and count."""
    precision = np.zeros((3, 3))
    precision[:2, :2] = np.linalg.inv(prior.covariance(SPEED))
    precision[2, 2] = (SPEED * JUMP) ** -2
    estimates = []
    for n in range(t.size):
        times, offsets = t[:n + 1], y[:n + 1]

        def fit(design, prior_precision):
            posterior = design.T @ design / SIGMA ** 2 + prior_precision
            moment = design.T @ offsets / SIGMA ** 2
            mean = np.linalg.solve(posterior, moment)
            evidence = 0.5 * (moment @ mean - np.linalg.slogdet(posterior)[1]
                              + np.linalg.slogdet(prior_precision)[1])
            return evidence, mean

        base = np.column_stack((np.ones_like(times), times - t[0]))
        if onset is not None:
            if times[-1] <= onset:
                estimates.append(fit(base, precision[:2, :2])[1][1])
            else:
                design = np.column_stack((base, np.clip(times - onset, 0.0, None)))
                mean = fit(design, precision)[1]
                estimates.append(mean[1] + mean[2])
            continue
        evidence, mean = fit(base, precision[:2, :2])
        logs = [evidence + math.log(1.0 - RATE * (times[-1] - t[0]))]
        slopes = [mean[1]]
        for tau in np.arange(t[0], t[-1], grid):
            if not np.any(times > tau):
                continue
            design = np.column_stack((base, np.clip(times - tau, 0.0, None)))
            evidence, mean = fit(design, precision)
            logs.append(evidence + math.log(RATE * grid))
            slopes.append(mean[1] + mean[2])
        weights = np.exp(np.array(logs) - max(logs))
        estimates.append(weights @ np.array(slopes) / weights.sum())
    return np.array(estimates)


def noisy_step(seed, count=40, sigma=SIGMA, slope=0.1):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(-1.0, 2.0, count))
    return t, slope * np.clip(t, 0.0, None) + rng.normal(0.0, sigma, t.size)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_posterior_mean_equals_one_regression_per_onset(seed):
    t, y = noisy_step(seed)
    prior = Prior(offset_std=0.003, slip_std=0.002, correlation=0.6 * (seed - 1))
    found = slope_estimates(t, y, SPEED, SIGMA, prior, JUMP, RATE, grid=0.05)
    np.testing.assert_allclose(found, brute_force(t, y, prior, 0.05), rtol=0.0, atol=1e-12)


def test_epoch_stamps_give_the_same_estimates():
    t, y = noisy_step(3)
    prior = Prior(offset_std=0.003, slip_std=0.002)
    found = slope_estimates(t, y, SPEED, SIGMA, prior, JUMP, RATE)
    shifted = slope_estimates(t + 1.7e9, y, SPEED, SIGMA, prior, JUMP, RATE)
    np.testing.assert_allclose(shifted, found, rtol=0.0, atol=1e-6)


def test_told_onset_is_the_regression_with_that_onset():
    t, y = noisy_step(4)
    prior = Prior(offset_std=0.003, slip_std=0.002, onset_known=True)
    found = slope_estimates(t, y, SPEED, SIGMA, prior, JUMP, RATE, onset=0.0)
    np.testing.assert_allclose(found, brute_force(t, y, prior, 0.05, onset=0.0), rtol=0.0,
                               atol=1e-12)


def test_a_clear_step_is_found_and_no_step_leaves_the_slope_alone():
    t = np.arange(-1.0, 2.0, 0.02)
    rng = np.random.default_rng(5)
    prior = Prior(offset_std=0.003, slip_std=0.002)
    noise = rng.normal(0.0, 0.002, t.size)
    stepped = slope_estimates(t, 0.12 * np.clip(t, 0.0, None) + noise, SPEED, 0.002, prior,
                              JUMP, RATE)
    assert np.all(np.abs(stepped[t < 0.0]) < 0.01)
    assert np.all(np.abs(stepped[t > 0.5] - 0.12) < 0.01)
    flat = slope_estimates(t, noise, SPEED, 0.002, prior, JUMP, RATE)
    assert np.max(np.abs(flat)) < 0.01


def test_knowing_the_onset_settles_sooner_than_not():
    prior = Prior(offset_std=0.0037, slip_std=0.0021)
    told = settle_fraction(Prior(prior.offset_std, prior.slip_std, True), 0.02, 30, seed=1)
    unknown = settle_fraction(prior, 0.02, 30, seed=1)
    assert np.all(np.isfinite(unknown))
    assert np.mean(told) < np.mean(unknown)


@pytest.mark.parametrize('t, y, rate, name', [
    ([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], RATE, 't'),
    ([0.0, 1.0], [0.0], RATE, 't'),
    ([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], 0.6, 'change_rate'),
    ([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], 0.0, 'change_rate'),
])
def test_bad_input_is_refused_naming_it(t, y, rate, name):
    with pytest.raises(ValueError, match=name):
        slope_estimates(t, y, SPEED, SIGMA, Prior(0.003, 0.002), JUMP, rate)
