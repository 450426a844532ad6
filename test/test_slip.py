"""Slip profiles from plain dicts, flat parameters, and the measurement noise model; no ROS."""

import math

from lhd_smpc.slip import (MAX_SLIP, MeasurementNoise, paper_harsh_switching, PAPER_SLIP_SETS,
                           slip_profile, spec_from_flat)
import numpy as np
import pytest


def test_empty_spec_is_zero_slip():
    assert slip_profile(None)(3.0, 1.0, 2.0, 5.0) == (0.0, 0.0)
    assert slip_profile({})(3.0, 1.0, 2.0, 5.0) == (0.0, 0.0)


def test_constant_alpha_equals_beta_unless_set_apart():
    assert slip_profile({'type': 'constant', 'beta': 0.03})(0, 0, 0, 0) == (0.03, 0.03)
    assert slip_profile({'type': 'constant', 'beta': [0.03], 'alpha': [0.01]})(9, 1, 1, 1) \
        == (0.01, 0.03)


def test_piecewise_time_switches_at_its_start_times():
    profile = slip_profile({'type': 'piecewise_time', 'times': [10.0, 20.0, 30.0],
                            'beta': [0.01, 0.03, 0.07], 'alpha': [0.0, 0.02, 0.05]})
    assert profile(0.0, 0, 0, 0) == (0.0, 0.01)
    assert profile(19.999, 0, 0, 1e6) == (0.0, 0.01)
    assert profile(20.0, 0, 0, 0) == (0.02, 0.03)
    assert profile(1000.0, 0, 0, 0) == (0.05, 0.07)


def test_piecewise_distance_follows_distance_not_time():
    profile = slip_profile({'type': 'piecewise_distance', 'distances': [0.0, 5.0],
                            'beta': [0.0, 0.04]})
    assert profile(1000.0, 0, 0, 4.9) == (0.0, 0.0)
    assert profile(0.0, 0, 0, 5.0) == (0.04, 0.04)


def test_paper_harsh_switching_visits_all_three_sets_with_big_jumps():
    spec = paper_harsh_switching()
    profile = slip_profile(spec)
    times = np.arange(0.0, 400.0, 1.0)
    beta = np.array([profile(t, 0, 0, 0)[1] for t in times])
    alpha = np.array([profile(t, 0, 0, 0)[0] for t in times])
    np.testing.assert_array_equal(alpha, beta)
    sets = [np.sum((np.abs(beta) > low if low > 0 else np.abs(beta) >= 0) & (np.abs(beta) <= high))
            for low, high in PAPER_SLIP_SETS]
    assert all(count > 0 for count in sets) and sum(sets) == len(times)
    jumps = np.abs(np.diff(beta))
    assert np.count_nonzero(jumps) >= 6
    assert np.max(jumps) >= 0.05  # a harsh switch between the first and the last set
    assert np.all(np.diff(spec['times']) == 50.0) and spec['times'][-1] < 400.0


def test_regions_first_box_wins_and_background_elsewhere():
    spec = {'type': 'regions', 'boxes': [[0.0, 0.0, 2.0, 2.0], [1.0, 1.0, 5.0, 5.0]],
            'beta': [0.05, 0.02], 'background_beta': 0.01}
    profile = slip_profile(spec)
    assert profile(0, 1.5, 1.5, 0) == (0.05, 0.05)
    assert profile(0, 4.0, 4.0, 0) == (0.02, 0.02)
    assert profile(0, -1.0, 0.0, 0) == (0.01, 0.01)
    flat = slip_profile({'type': 'regions', 'boxes': [0.0, 0.0, 2.0, 2.0], 'beta': [0.05],
                         'alpha': [0.03], 'background_beta': 0.01, 'background_alpha': 0.0})
    assert flat(0, 1.0, 1.0, 0) == (0.03, 0.05)
    assert flat(0, 3.0, 1.0, 0) == (0.0, 0.01)


def test_random_walk_is_reproducible_whatever_the_query_order():
    spec = {'type': 'random_walk', 'beta': 0.03, 'sigma': 0.01, 'step': 0.5, 'seed': 7}
    forward = slip_profile(spec)
    first = [forward(t, 0, 0, 0) for t in np.arange(0.0, 100.0, 0.25)]
    backward = slip_profile(spec)
    backward(99.9, 0, 0, 0)
    second = [backward(t, 0, 0, 0) for t in np.arange(0.0, 100.0, 0.25)]
    assert first == second
    other = slip_profile(dict(spec, seed=8))
    assert [other(t, 0, 0, 0) for t in np.arange(0.0, 100.0, 0.25)] != first
    assert first[0] == (0.03, 0.03)
    assert forward(0.4, 0, 0, 0) == forward(0.0, 0, 0, 0)  # held over a sample step
    assert all(a == b for a, b in first)


def test_random_walk_statistics_limits_and_separate_alpha():
    walk = slip_profile({'type': 'random_walk', 'beta': 0.0, 'alpha': 0.0, 'sigma': 0.002,
                         'step': 1.0, 'limits': [-0.5, 0.5], 'seed': 1})
    samples = np.array([walk(float(t), 0, 0, 0) for t in range(5000)])
    increments = np.diff(samples[:, 1])
    assert np.std(increments) == pytest.approx(0.002, rel=0.05)
    assert not np.allclose(samples[:, 0], samples[:, 1])  # alpha set apart: its own stream
    clipped = slip_profile({'type': 'random_walk', 'beta': 0.05, 'sigma': 0.05,
                            'limits': [0.0, 0.09], 'seed': 2})
    values = np.array([clipped(float(t), 0, 0, 0)[1] for t in range(2000)])
    assert values.min() >= 0.0 and values.max() <= 0.09
    assert values.min() == 0.0 and values.max() == 0.09


def test_random_walk_mean_reversion_bounds_the_spread():
    tau, sigma = 5.0, 0.01
    walk = slip_profile({'type': 'random_walk', 'beta': 0.02, 'sigma': sigma, 'step': 0.5,
                         'time_constant': tau, 'limits': [-0.5, 0.5], 'seed': 3})
    values = np.array([walk(0.5 * k, 0, 0, 0)[1] for k in range(40000)])
    assert np.mean(values) == pytest.approx(0.02, abs=0.003)
    assert np.std(values) == pytest.approx(sigma * math.sqrt(tau / 2), rel=0.1)


@pytest.mark.parametrize('spec, key', [
    ({'type': 'icy'}, 'slip.type'),
    ({'type': 'constant'}, 'slip.beta'),
    ({'type': 'constant', 'beta': math.nan}, 'slip.beta'),
    ({'type': 'constant', 'beta': MAX_SLIP + 0.1}, 'slip.beta'),
    ({'type': 'constant', 'beta': [0.01, 0.02]}, 'slip.beta'),
    ({'type': 'piecewise_time', 'times': [0.0, 0.0], 'beta': [0.01, 0.02]}, 'slip.times'),
    ({'type': 'piecewise_time', 'times': [0.0, 1.0], 'beta': [0.01]}, 'slip.beta'),
    ({'type': 'piecewise_time', 'times': [0.0, 1.0], 'beta': [0.01, 0.02], 'alpha': [0.0]},
     'slip.alpha'),
    ({'type': 'piecewise_distance', 'beta': [0.01]}, 'slip.distances'),
    ({'type': 'regions', 'boxes': [0.0, 0.0, 1.0], 'beta': [0.01]}, 'slip.boxes'),
    ({'type': 'regions', 'boxes': [2.0, 0.0, 1.0, 1.0], 'beta': [0.01]}, 'slip.boxes'),
    ({'type': 'regions', 'boxes': [0.0, 0.0, 1.0, 1.0], 'beta': [0.01],
      'background_beta': 1.0}, 'slip.background_beta'),
    ({'type': 'random_walk', 'beta': 0.0, 'sigma': -1.0}, 'slip.sigma'),
    ({'type': 'random_walk', 'beta': 0.0, 'step': 0.0}, 'slip.step'),
    ({'type': 'random_walk', 'beta': 0.0, 'limits': [0.1, 0.0]}, 'slip.limits'),
    ({'type': 'random_walk', 'beta': 0.0, 'seed': -1}, 'slip.seed'),
])
def test_bad_specs_are_refused_naming_the_key(spec, key):
    with pytest.raises(ValueError, match=key.replace('.', r'\.')):
        slip_profile(spec)


def test_flat_parameters_build_the_spec():
    flat = {'slip.type': 'piecewise_time', 'slip.times': [0.0, 5.0], 'slip.beta': [0.01, 0.07],
            'slip.alpha_equal': True, 'slip.alpha': [0.0], 'slip.distances': [0.0],
            'slip.sigma': 0.1}
    spec = spec_from_flat(flat)
    assert spec == {'type': 'piecewise_time', 'times': [0.0, 5.0], 'beta': [0.01, 0.07]}
    assert slip_profile(spec)(6.0, 0, 0, 0) == (0.07, 0.07)
    flat.update({'slip.alpha_equal': False, 'slip.alpha': [0.0, 0.02]})
    assert slip_profile(spec_from_flat(flat))(6.0, 0, 0, 0) == (0.02, 0.07)
    walk = spec_from_flat({'slip.type': 'random_walk', 'slip.beta': [0.0]}, seed=4)
    assert walk['seed'] == 4
    with pytest.raises(ValueError, match='slip.type'):
        spec_from_flat({'slip.type': 'mud'})
    with pytest.raises(ValueError, match='alpha_equal'):
        spec_from_flat({'slip.type': 'constant', 'slip.alpha_equal': 'yes'})


def test_noise_is_seeded_unbiased_and_leaves_the_state_alone():
    state = np.array([1.0, 2.0, 0.3, 0.1])
    noise = MeasurementNoise(position_std=0.05, heading_std=0.01, articulation_std=0.002,
                             seed=5)
    draws = np.array([noise.apply(state) for _ in range(20000)])
    np.testing.assert_array_equal(state, [1.0, 2.0, 0.3, 0.1])
    np.testing.assert_allclose(draws.mean(axis=0), state, atol=0.002)
    np.testing.assert_allclose(draws.std(axis=0), noise.std, rtol=0.03)
    np.testing.assert_allclose(noise.variance, [0.0025, 0.0025, 1e-4, 4e-6])
    assert abs(np.corrcoef(draws[:, 0], draws[:, 1])[0, 1]) < 0.03
    again = MeasurementNoise(position_std=0.05, heading_std=0.01, articulation_std=0.002,
                             seed=5)
    np.testing.assert_array_equal(again.apply(state), draws[0])
    noise.reset()
    np.testing.assert_array_equal(noise.apply(state), draws[0])
    other = MeasurementNoise(position_std=0.05, seed=6)
    assert not np.array_equal(other.apply(state)[:2], draws[0][:2])
    np.testing.assert_array_equal(MeasurementNoise().apply(state), state)


@pytest.mark.parametrize('field, value', [
    ('position_std', -0.1), ('heading_std', math.nan), ('articulation_std', math.inf),
    ('seed', -3), ('seed', 1.5)])
def test_noise_refuses_bad_fields(field, value):
    with pytest.raises(ValueError, match=field):
        MeasurementNoise(**{field: value})
