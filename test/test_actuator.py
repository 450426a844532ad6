"""The articulation actuator, the command buffer and the localisation faults (core)."""

import math

from lhd_smpc.actuator import (ActuatorParams, CommandBuffer, lag_response, LagState)
from lhd_smpc.identification import (ActuatorIdentifier, BOUND_MARGIN,
                                     IDENTIFICATION_PERIOD, OnlineIdentification)
from lhd_smpc.localization import Localization, LocalizationSettings
from lhd_smpc.vehicle import GAMMA, Simulator, VehicleParams
import numpy as np
import pytest


def step_gamma(t, rate, tau, delay):
    """Articulation after a rate step at t = 0 through dead time and lag (closed form)."""
    s = max(t - delay, 0.0)
    return rate * (s - tau * (1.0 - math.exp(-s / tau))) if tau else rate * s


def test_lag_response_is_the_exact_exponential_and_its_mean():
    end, mean = lag_response(0.1, 0.4, 0.2, 0.3)
    assert end == pytest.approx(0.4 - 0.3 * math.exp(-0.2 / 0.3), abs=1e-15)
    assert mean == pytest.approx(0.4 - 0.3 * 0.3 / 0.2 * (1.0 - math.exp(-0.2 / 0.3)),
                                 abs=1e-15)
    assert lag_response(0.1, 0.4, 0.2, 0.0) == (0.4, 0.4)


def test_simulator_articulation_follows_dead_time_and_lag_exactly():
    sim = Simulator(actuator=ActuatorParams(time_constant=0.3, delay=0.1))
    for k in range(1, 11):
        sim.advance(0.2, 0.2)
        assert sim.state[GAMMA] == pytest.approx(step_gamma(0.2 * k, 0.2, 0.3, 0.1),
                                                 abs=1e-12)
    assert sim.gamma_rate == pytest.approx(0.2 * (1.0 - math.exp(-1.9 / 0.3)), abs=1e-12)


def test_simulator_dead_time_splits_steps_where_the_delayed_command_changes():
    sim = Simulator(actuator=ActuatorParams(delay=0.07), dt=0.05)
    sim.advance(0.3, 0.2)
    sim.advance(-0.1, 0.2)
    # 0.13 s at 0.3, then 0.2 s at 0.3 -> 0.07 s at 0.3 and 0.13 s at -0.1.
    assert sim.state[GAMMA] == pytest.approx(0.3 * 0.2 - 0.1 * 0.13, abs=1e-12)


def test_simulator_actuator_stops_at_the_articulation_bound():
    params = VehicleParams()
    sim = Simulator(params, actuator=ActuatorParams(time_constant=0.2))
    for _ in range(30):
        sim.advance(params.gamma_rate_max, 0.2)
    assert sim.state[GAMMA] == pytest.approx(params.gamma_max, abs=1e-12)
    assert sim.gamma_rate == 0.0


def test_simulator_ideal_actuator_is_the_paper_plant_bit_for_bit():
    runs = []
    for actuator in (None, ActuatorParams()):
        sim = Simulator(state=(0.0, 0.0, 0.2, 0.1), actuator=actuator)
        for u in (0.3, -0.2, 0.5, 0.0):
            sim.advance(u, 0.2)
        runs.append(sim.state)
    assert np.array_equal(runs[0], runs[1])


def test_actuator_params_refuse_negative_values():
    with pytest.raises(ValueError, match='time_constant'):
        ActuatorParams(time_constant=-0.1)
    with pytest.raises(ValueError, match='delay'):
        ActuatorParams(delay=math.nan)


def test_command_buffer_segments_cover_the_interval_through_the_dead_time():
    buffer = CommandBuffer()
    buffer.push(0.0, 1.0)
    buffer.push(0.2, 2.0)
    buffer.push(0.4, 3.0)
    pieces = buffer.segments(0.25, 0.55, delay=0.1)
    assert [c for _, c in pieces] == [1.0, 2.0, 3.0]
    assert [d for d, _ in pieces] == pytest.approx([0.05, 0.2, 0.05])
    assert buffer.value_at(-1.0) == 0.0 and buffer.value_at(0.3) == 2.0


def test_command_buffer_keeps_one_command_before_its_window_and_replaces_a_late_tail():
    buffer = CommandBuffer(keep=1.0)
    for k in range(10):
        buffer.push(0.2 * k, float(k))
    assert buffer.commands == [3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0] and buffer.initial == 2.0
    assert buffer.stamps[0] < 1.8 - 1.0 <= buffer.stamps[1]
    buffer.push(np.float64(1.0), 7)  # not after the newest: the tail from 1.0 is replaced
    assert buffer.stamps == pytest.approx([0.6, 0.8, 1.0]) and buffer.commands == [3.0, 4.0, 7.0]
    assert all(type(value) is float for value in buffer.stamps + buffer.commands)
    for stamp, command, name in ((math.nan, 0.0, 'stamp'), (2.0, math.inf, 'command'),
                                 (2.0, True, 'command')):
        with pytest.raises(ValueError, match=name):
            buffer.push(stamp, command)
    assert buffer.commands == [3.0, 4.0, 7.0]


def test_lag_state_follows_the_commands_as_the_plant_does():
    params = ActuatorParams(time_constant=0.3, delay=0.1)
    sim = Simulator(actuator=params)
    buffer = CommandBuffer()
    lag = LagState(params, buffer)
    lag.rate_at(0.0)
    for k, u in enumerate((0.2, -0.1, 0.3, 0.3, 0.0)):
        buffer.push(0.2 * k, u)
        sim.advance(u, 0.2)
        assert lag.rate_at(0.2 * (k + 1)) == pytest.approx(sim.gamma_rate, abs=1e-12)


def test_localization_delivers_late_with_the_true_stamp():
    faults = Localization(LocalizationSettings(latency=0.05))
    delivered = []
    for k in range(10):
        faults.push(0.02 * k, np.full(4, float(k)))
        delivered += [(0.02 * k, stamp) for stamp, *_ in faults.deliver(0.02 * k)]
    assert delivered and all(now - stamp >= 0.05 - 1e-9 for now, stamp in delivered)
    assert all(now - stamp < 0.07 for now, stamp in delivered)


def test_localization_glitch_moves_the_position_for_its_duration_only():
    faults = Localization(LocalizationSettings(glitch_offset=(0.0, 0.5), glitch_start=1.0,
                                               glitch_duration=0.5))
    for k in range(20):
        faults.push(0.1 * k, np.zeros(4))
    samples = faults.deliver(10.0)
    moved = [stamp for stamp, state in samples if state[1] == 0.5]
    assert moved == pytest.approx([1.0, 1.1, 1.2, 1.3, 1.4])
    assert all(state[0] == 0.0 for _, state in samples)


def test_localization_dropouts_and_outliers_are_seeded():
    settings = LocalizationSettings(dropout_probability=0.2, outlier_probability=0.1,
                                    outlier_size=1.0, seed=3)
    counts = []
    for _ in range(2):
        faults = Localization(settings)
        for k in range(1000):
            faults.push(0.01 * k, np.zeros(4))
        samples = faults.deliver(100.0)
        jumps = [np.hypot(*state[:2]) for _, state in samples if state[:2].any()]
        assert jumps == pytest.approx([1.0] * len(jumps))
        counts.append((faults.dropped, len(jumps)))
    assert counts[0] == counts[1]
    assert 150 < counts[0][0] < 250 and 50 < counts[0][1] < 120


def test_localization_refuses_a_certain_dropout():
    with pytest.raises(ValueError, match='dropout_probability'):
        LocalizationSettings(dropout_probability=1.0)


@pytest.mark.parametrize('tau, delay, pieces', [(0.3, 0.1, 10), (0.0, 0.0, 10), (0.5, 0.2, 4),
                                                (0.1, 0.0, 1), (0.0, 0.1, 1), (0.0, 0.2, 1),
                                                (0.5, 0.2, 1)])
def test_identifier_recovers_lag_and_dead_time_from_commands_and_rates(tau, delay, pieces):
    rng = np.random.default_rng(1)
    sim = Simulator(actuator=ActuatorParams(tau, delay))
    identifier = ActuatorIdentifier()
    for _ in range(60):
        u = 0.05 * rng.standard_normal()
        identifier.command(sim.time, u)
        for _ in range(pieces):
            identifier.sample(sim.time + 0.2 / pieces, sim.advance(u, 0.2 / pieces))
    estimate = identifier.fit()
    assert estimate.time_constant == pytest.approx(tau, abs=1e-6)
    assert estimate.delay == pytest.approx(delay, abs=1e-9)


@pytest.mark.parametrize('seed', range(6))
def test_identifier_of_an_ideal_actuator_is_not_decided_by_the_rounding(seed):
    # One sample per command and the rates equal to the commands but for rounding-sized
    # differences: the lag's coefficient has nothing but the rounding to fit (a closed loop
    # over ROS and the same loop without it then identified tau 0.14 s and 0 s).
    rng = np.random.default_rng(seed)
    sim = Simulator(actuator=ActuatorParams(0.0, 0.0))
    identifier = ActuatorIdentifier()
    for _ in range(40):
        u = 0.05 * rng.standard_normal()
        identifier.command(sim.time, u)
        identifier.sample(sim.time + 0.2, sim.advance(u, 0.2) + 1e-15 * rng.standard_normal())
    estimate = identifier.fit()
    assert (estimate.time_constant, estimate.delay) == (0.0, 0.0)


def test_identifier_gives_no_lag_longer_than_its_limit():
    # A hinge that hardly follows the commands (as one held on a bound): a lag of 5 s, beyond
    # max_time_constant (2 s), is no estimate the controller would retune to.
    rng = np.random.default_rng(3)
    sim = Simulator(actuator=ActuatorParams(5.0, 0.0))
    identifier = ActuatorIdentifier()
    for _ in range(40):
        u = 0.05 * rng.standard_normal()
        identifier.command(sim.time, u)
        identifier.sample(sim.time + 0.2, sim.advance(u, 0.2))
    assert identifier.fit() is None and identifier.estimate is None


def test_identifier_gives_nothing_without_excitation():
    identifier = ActuatorIdentifier()
    sim = Simulator(actuator=ActuatorParams(0.3, 0.1))
    for _ in range(60):
        identifier.command(sim.time, 0.1)
        identifier.sample(sim.time + 0.2, sim.advance(0.1, 0.2))
    assert identifier.fit() is None and identifier.estimate is None


@pytest.mark.parametrize('told', [True, False])
def test_identifier_leaves_out_the_samples_on_an_articulation_bound(told):
    # The hinge is pushed onto gamma_max for a while: there it stops, whatever the valve does,
    # which a first-order lag cannot fit. Told which samples sat on the bound, the identifier
    # fits the lag from the others; not told, it fits the wrong lag.
    rng = np.random.default_rng(5)
    sim = Simulator(actuator=ActuatorParams(0.3, 0.1))
    identifier = ActuatorIdentifier()
    on_bound = 0
    for k in range(60):  # 12 s: the last 8 s (the window) hold the 3.6 s pushed to the bound
        u = 0.45 if 30 <= k < 48 else 0.05 * rng.standard_normal()
        identifier.command(sim.time, u)
        for _ in range(4):
            rate = sim.advance(u, 0.05)
            constrained = sim.state[3] >= sim.params.gamma_max - BOUND_MARGIN
            on_bound += constrained
            identifier.sample(sim.time, rate, constrained and told)
    assert on_bound > 20
    estimate = identifier.fit()
    if told:
        assert estimate.time_constant == pytest.approx(0.3, abs=1e-3)
        assert estimate.delay == pytest.approx(0.1, abs=1e-9)
    else:
        assert estimate is None or abs(estimate.time_constant - 0.3) > 0.03


def test_online_identification_hands_over_an_actuator_only_when_it_moved():
    rng = np.random.default_rng(2)
    sim = Simulator(actuator=ActuatorParams(0.3, 0.1))
    online = OnlineIdentification(sim.params)
    assert online.retune(0.0, ActuatorParams()) is None  # nothing to fit yet
    for _ in range(60):
        u = 0.05 * rng.standard_normal()
        online.command(sim.time, u)
        for _ in range(4):
            rate = sim.advance(u, 0.05)
            online.observe_rate(sim.time, rate, sim.state[3])
    identified = online.retune(sim.time, ActuatorParams())
    assert identified.time_constant == pytest.approx(0.3, abs=1e-6)
    assert identified.delay == pytest.approx(0.1, abs=1e-9)
    # A fit within the retune thresholds of the actuator in use hands nothing over, and no
    # fit is due again before IDENTIFICATION_PERIOD.
    assert online.retune(sim.time + IDENTIFICATION_PERIOD, ActuatorParams(0.31, 0.105)) is None
    assert online.retune(sim.time + IDENTIFICATION_PERIOD + 0.5, ActuatorParams()) is None
