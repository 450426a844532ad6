"""The plant's speed without ROS: profiles by time and distance, and stop-and-go in the loop."""

from lhd_smpc.metrics import summarize
from lhd_smpc.scenario import run
from lhd_smpc.settings import speed_profile_of
from lhd_smpc.speed import cycle_profile, SpeedProfile
from lhd_smpc.tools.benchmarks import drive
import numpy as np
import pytest


def test_a_time_profile_is_linear_between_its_breaks_and_holds_its_ends():
    profile = SpeedProfile('time', (0.0, 10.0, 14.0, 19.0, 23.0), (2.0, 2.0, 0.0, 0.0, -1.5))
    assert profile(-1.0, 0.0) == 2.0
    assert profile(12.0, 99.0) == pytest.approx(1.0)
    assert profile(16.0, 0.0) == 0.0
    assert profile(21.0, 0.0) == pytest.approx(-0.75)
    assert profile(100.0, 0.0) == -1.5


def test_a_distance_profile_creeps_where_it_would_stop_short_of_its_last_break():
    profile = SpeedProfile('distance', (0.0, 10.0, 20.0), (1.0, 0.0, -1.0), creep=0.1)
    assert profile(0.0, 5.0) == pytest.approx(0.5)
    assert profile(0.0, 9.99) == pytest.approx(0.1), 'towards the stop: creeps forward'
    assert profile(0.0, 10.01) == pytest.approx(-0.1), 'after it: creeps in the next direction'
    assert profile(0.0, 30.0) == -1.0


def test_a_distance_profile_stands_at_a_stop_then_drives_on_the_other_way():
    profile = SpeedProfile('distance', (0.0, 10.0, 20.0), (1.0, 0.0, -1.0), creep=0.1,
                           stand=5.0)
    assert profile(0.0, 9.99) == pytest.approx(0.1)
    assert profile(12.0, 10.02) == 0.0, 'arrived at 12 s'
    assert profile(16.9, 10.02) == 0.0
    assert profile(17.1, 10.02) == pytest.approx(-0.1), 'after 5 s, on in reverse'
    assert profile(30.0, 15.0) == pytest.approx(-0.5)
    profile.reset()
    assert profile(40.0, 10.02) == 0.0, 'reset: the stop is new again'


def test_a_stop_by_distance_in_the_loop_stands_near_its_distance():
    parameters = drive.paper_parameters(kinematic_sim={
        'speed_profile.type': 'distance', 'speed_profile.breaks': [0.0, 20.0, 30.0, 34.0],
        'speed_profile.values': [2.0, 2.0, 0.0, 2.0], 'speed_profile.stand': 5.0})
    trace = run(parameters, duration=40.0).trace
    steps = np.hypot(np.diff(trace.x), np.diff(trace.y))
    standing = trace.t[1:][steps < 1e-9]
    assert 5.0 - 0.2 - 1e-9 <= standing.size * 0.2 <= 5.0 + 0.4
    travelled = np.concatenate(([0.0], np.cumsum(steps)))
    stop = travelled[np.flatnonzero(steps < 1e-9)[0]]
    assert stop == pytest.approx(30.0, abs=0.05), 'stopped at its distance'
    assert summarize(trace)['rms_e_d_m'] < 0.03


@pytest.mark.parametrize('kwargs, match', [
    ({'by': 'space'}, 'by: expected one of time, distance'),
    ({'breaks': (0.0, 0.0), 'values': (1.0, 1.0)}, 'strictly increasing'),
    ({'breaks': (0.0,), 'values': (1.0, 2.0)}, 'the same positive count'),
    ({'values': (float('nan'),)}, 'values: must be finite'),
    ({'values': (60.0,)}, 'beyond'),
])
def test_a_bad_profile_is_refused_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SpeedProfile(**kwargs)


def test_settings_build_the_profile_of_the_kinematic_sim_parameters():
    assert speed_profile_of({'speed': -1.0})(5.0, 5.0) == -1.0
    profile = speed_profile_of({'speed': 2.0, 'speed_profile.type': 'distance',
                                'speed_profile.breaks': [0.0, 10.0],
                                'speed_profile.values': [1.0, 2.0]})
    assert profile(0.0, 5.0) == pytest.approx(1.5)
    with pytest.raises(ValueError, match='speed_profile.type'):
        speed_profile_of({'speed': 2.0, 'speed_profile.type': 'sometimes'})


def test_a_cycle_profile_drives_each_segment_length_and_stands_at_each_stop():
    lengths, directions = (12.0, 3.0, 20.0), (1, -1, 1)
    profile = cycle_profile(lengths, directions, speed=2.0, acceleration=0.5, stand=4.0)
    t = np.linspace(0.0, profile.breaks[-1], 200_001)
    v = np.array([profile(value, 0.0) for value in t])
    dt = t[1] - t[0]
    assert np.sum(v[v > 0.0]) * dt == pytest.approx(12.0 + 20.0, rel=1e-3)
    assert -np.sum(v[v < 0.0]) * dt == pytest.approx(3.0, rel=1e-3)
    assert np.sum(np.abs(v) * dt) == pytest.approx(sum(lengths), rel=1e-3)
    assert np.abs(v).max() == pytest.approx(2.0)
    assert np.count_nonzero(v == 0.0) * dt == pytest.approx(3 * 4.0, rel=1e-2)


def test_a_step_is_driven_at_the_speed_of_its_middle():
    by_time = SpeedProfile('time', (0.0, 10.0), (0.0, 2.0))
    assert by_time.over(2.0, 3.0, 0.0, 0.6) == pytest.approx(0.8)  # v(4 s)
    by_distance = SpeedProfile('distance', (0.0, 10.0), (2.0, -2.0))
    # From 4.5 m at -0.4 m/s, 1 s: the middle is 4.7 m travelled (|v| adds up).
    assert by_distance.over(1.0, 0.0, 4.5, -0.4) == pytest.approx(2.0 - 0.4 * 4.7)
    assert by_distance.over(1.0, 0.0, 4.5, 0.0) == pytest.approx(2.0 - 0.4 * 4.5)


@pytest.mark.parametrize('lengths, directions, match', [
    ((12.0, 0.0), (1, -1), 'lengths: must be > 0'),
    ((12.0, float('nan')), (1, -1), 'lengths: must be finite'),
    ((12.0, 3.0), (1, 0), 'directions: expected'),
    ((12.0, 3.0), (1,), 'directions: expected'),
])
def test_a_cycle_profile_refuses_a_bad_segment_naming_it(lengths, directions, match):
    with pytest.raises(ValueError, match=match):
        cycle_profile(lengths, directions, speed=2.0, acceleration=0.5, stand=4.0)
    with pytest.raises(ValueError, match='speed: expected one value or 2, got 3'):
        cycle_profile((12.0, 3.0), (1, -1), speed=(2.0, 1.5, 1.0), acceleration=0.5, stand=4.0)


def test_stop_and_go_keeps_the_tracking_without_wind_up_or_bound():
    """2 m/s, a ramp to 0, 5 s standing, a ramp up (the issue's target RMS <= 0.015 m)."""
    trace = drive.stop_and_go().trace
    metrics = summarize(trace, settle_time=10.0)
    assert metrics['rms_e_d_m'] <= 0.015
    assert metrics['gamma_violations'] == 0 and metrics['non_finite_commands'] == 0
    assert np.abs(trace.u).max() < 0.5, 'the rate bound is never hit'
    standing = (trace.t > 24.5) & (trace.t < 29.0)
    assert np.ptp(trace.x[standing]) < 1e-9, 'the vehicle stands'
    assert np.abs(trace.u[standing]).max() < 0.05, 'no command builds up while standing'
    after = trace.t > 29.0
    assert np.abs(trace.e_d[after]).max() < 0.06, 'no wind-up when it drives again'
