"""The articulation actuator, the command buffer and the localisation faults (core)."""

import math

from lhd_smpc.actuator import (ActuatorParams, CommandBuffer, lag_response, LagState, MAX_DELAY,
                               MAX_TIME_CONSTANT)
from lhd_smpc.identification import (ActuatorEstimate, ActuatorIdentifier, BOUND_MARGIN,
                                     IDENTIFICATION_PERIOD, IdentificationSettings,
                                     lag_coefficient, LAG_GRID,
                                     LAG_RESOLUTION, OnlineIdentification, step_coefficient)
from lhd_smpc.localization import Localization, LocalizationSettings
from lhd_smpc.mpc import MpcSettings
from lhd_smpc.pure_pursuit import PurePursuit, PurePursuitSettings
from lhd_smpc.switching import SwitchingController
from lhd_smpc.vehicle import GAMMA, Simulator, VehicleParams
import numpy as np
import pytest
from scipy.optimize import minimize_scalar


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


def test_identification_settings_refuse_a_search_beyond_the_actuator_model():
    # A lag or dead time the actuator model refuses would fail the retune of a fit.
    with pytest.raises(ValueError, match='max_time_constant'):
        IdentificationSettings(max_time_constant=MAX_TIME_CONSTANT + 1.0)
    with pytest.raises(ValueError, match='max_delay'):
        IdentificationSettings(max_delay=MAX_DELAY + 0.1)
    IdentificationSettings(max_time_constant=MAX_TIME_CONSTANT, max_delay=MAX_DELAY)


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


def _least_cost(x1, x2, y, a):
    b = step_coefficient(a)
    return float(((y - a * x1 - b * x2) ** 2).sum())


def test_lag_coefficient_finds_the_least_cost_of_a_dense_search():
    # 500 random rows of the lag's equation (lags from a few per cent of the sample interval,
    # where b climbs to 1 steeper than any grid in a follows, to beyond the limit; noise from
    # none to much): the least cost over a in {0} and [a_min, slowest] (a_min: the smallest a
    # above 0 resolved), found by a dense search and a bounded Brent search around it, to
    # TIE of the rates' energy.
    rng = np.random.default_rng(7)
    slowest = math.exp(-0.2 / 2.0)
    a_min = LAG_RESOLUTION * slowest / (LAG_GRID - 1)
    lags = np.concatenate((rng.uniform(0.002, 0.1, 200), rng.uniform(0.1, 3.0, 300)))
    x1, x2 = rng.standard_normal((500, 40)), rng.standard_normal((500, 40))
    a = np.exp(-1.0 / lags)
    noise = rng.choice([0.0, 1e-6, 1e-3, 1e-1], 500)[:, None] * rng.standard_normal((500, 40))
    y = a[:, None] * x1 + step_coefficient(a)[:, None] * x2 + noise
    found = lag_coefficient(x1, x2, y, slowest)
    g = np.concatenate((np.geomspace(-1.0 / math.log(a_min), 1.0, 4000),
                        np.linspace(1.0, -1.0 / math.log(slowest), 20000)))
    dense = np.concatenate(([0.0], np.exp(-1.0 / g)))
    steps = step_coefficient(dense)
    for row in range(500):
        costs = ((y[row] - np.outer(dense, x1[row]) - np.outer(steps, x2[row])) ** 2).sum(1)
        best = int(np.argmin(costs))
        if best == dense.size - 1:  # the least at the limit: no fit
            assert math.isnan(found[row]), row
            continue
        if best > 0:
            low, high = dense[max(best - 1, 1)], dense[best + 1]
            refined = minimize_scalar(lambda v: _least_cost(x1[row], x2[row], y[row], v),
                                      bounds=(low, high), method='bounded',
                                      options={'xatol': 1e-13}).x
            best_cost = min(costs[best], _least_cost(x1[row], x2[row], y[row], refined))
        else:
            best_cost = costs[0]
        assert math.isfinite(found[row]), row
        cost = _least_cost(x1[row], x2[row], y[row], found[row])
        # Equal to the identifier's TIE of the rates' energy.
        assert cost <= best_cost + 1e-12 * float(y[row] @ y[row]), (row, lags[row], found[row])


def _hydraulic_loop(controllers, steps=40, seed=6):
    """
    Drive each controller on a hydraulic plant of its own (tau 0.3 s, d 0.1 s).

    :return: the commands per step and controller, and per controller the first step whose
        command came from a changed actuator and the first after which its ``after_step``
        changed it (each None if none)
    """
    rng = np.random.default_rng(seed)
    plants = [Simulator(actuator=ActuatorParams(0.3, 0.1)) for _ in controllers]
    commands = []
    in_step, after = [None] * len(controllers), [None] * len(controllers)
    for k in range(steps):
        now = 0.2 * k
        errors = (0.1 * rng.standard_normal(), 0.05 * rng.standard_normal(), 0.0)
        row = []
        for index, (controller, plant) in enumerate(zip(controllers, plants)):
            used = controller.compensation.params
            if isinstance(controller, PurePursuit):
                line = np.column_stack((np.arange(0.0, 4.1, 0.4), np.zeros(11)))
                u = controller.step((0.0, errors[0], errors[1]), plant.state[3], line,
                                    now=now).u
            else:
                u = controller.step(np.array(errors), plant.state[3], 2.0, np.zeros(10), 0.0,
                                    0.0, now=now).u
            row.append(u)
            if controller.compensation.params != used and in_step[index] is None:
                in_step[index] = k
            if controller.after_step(now) and after[index] is None:
                after[index] = k
            for _ in range(4):
                rate = plant.advance(u, 0.05)
                controller.observe_rate(plant.time, rate, plant.state[3])
        commands.append(row)
    return np.array(commands), in_step, after


def _identifying_and_not(kind):
    def build(identifying):
        if kind == 'mpc':
            return SwitchingController(MpcSettings(actuator_identification=identifying))
        return PurePursuit(PurePursuitSettings(actuator_identification=identifying))
    return build(True), build(False)


def _count_fits(controller, monkeypatch):
    fits = []
    real_fit = controller.identifier.fit
    monkeypatch.setattr(controller.identifier, 'fit', lambda: fits.append(1) or real_fit())
    return fits


def _first_step(controller, kind):
    if kind == 'mpc':
        controller.step(np.zeros(3), 0.0, 2.0, np.zeros(10), 0.0, 0.0, now=0.0)
    else:
        controller.step((0.0, 0.0, 0.0), 0.0, np.zeros((11, 2)), now=0.0)


@pytest.mark.parametrize('kind', ['mpc', 'pure_pursuit'])
def test_the_first_estimate_is_fitted_in_the_step_and_acts_on_its_command(kind, monkeypatch):
    # Told nothing, the controller must not wait a step longer on the ideal actuator: until a
    # fit gave an estimate, a due fit runs in the step, and the estimate acts on that step's
    # command; not identifying, the step never fits.
    identifying, fixed = _identifying_and_not(kind)
    fits, fixed_fits = _count_fits(identifying, monkeypatch), _count_fits(fixed, monkeypatch)
    _first_step(identifying, kind)
    _first_step(fixed, kind)
    assert fits == [1] and not fixed_fits
    identifying.after_step(0.0)
    fixed.after_step(0.0)
    assert fits == [1] and fixed_fits == [1], 'one fit a period, for the diagnostics without'
    identifying, fixed = _identifying_and_not(kind)
    commands, (first, never), _ = _hydraulic_loop([identifying, fixed])
    assert never is None and first is not None and first < 30
    np.testing.assert_array_equal(commands[:first, 0], commands[:first, 1])
    assert commands[first, 0] != commands[first, 1]
    used = identifying.compensation.params
    assert used.time_constant == pytest.approx(0.3, abs=0.03)
    assert used.delay == pytest.approx(0.1, abs=0.015)
    # Not identifying, the fit still runs at its cadence, for the diagnostics.
    assert fixed.identifier.estimate is not None
    assert fixed.compensation.params == ActuatorParams()


@pytest.mark.parametrize('kind', ['mpc', 'pure_pursuit'])
def test_once_a_fit_gave_an_estimate_the_step_makes_no_fit_and_a_retune_acts_next_step(
        kind, monkeypatch):
    # An earlier fit found the ideal actuator (a window of straight driving, say): every later
    # fit runs once the step's command is out, and its retune acts from the next step on.
    identifying, fixed = _identifying_and_not(kind)
    ideal = ActuatorEstimate(time_constant=0.0, delay=0.0, residual=0.0, samples=20,
                             stamp=0.0)
    identifying.identifier.estimate = ideal
    fits = _count_fits(identifying, monkeypatch)
    _first_step(identifying, kind)
    assert not fits, 'a step must not fit once a fit gave an estimate'
    identifying.after_step(0.0)
    assert fits == [1]
    identifying, _ = _identifying_and_not(kind)
    identifying.identifier.estimate = ideal
    commands, (in_step, never), (retuned, _) = _hydraulic_loop([identifying, fixed])
    assert in_step is None and never is None
    assert retuned is not None and retuned < 30
    np.testing.assert_array_equal(commands[:retuned + 1, 0], commands[:retuned + 1, 1])
    assert commands[retuned + 1, 0] != commands[retuned + 1, 1]
    used = identifying.compensation.params
    assert used.time_constant == pytest.approx(0.3, abs=0.03)
    assert used.delay == pytest.approx(0.1, abs=0.015)
