"""
Benchmark the switching MPC: per-step latency over a closed loop of the paper scenario.

The loop: the paper circle (R = 10 m, v = 2 m/s, T_s = 0.2 s, N_p = 10, N_c = 5) for 400 s
under the paper's "harsh switching" slip (steps between 0.01, 0.03 and 0.07 every 50 s, known
to the controller), plant :func:`lhd_smpc.vehicle.integrate`. One row per model, solver
(``solver: osqp`` and ``daqp``, run one after the other) and mode: the latency of the whole
:meth:`lhd_smpc.switching.SwitchingController.step` (input checks, mode selection, the step
map, the warm-started solve or the unconstrained optimum, extraction), p50 / p99 / max in
microseconds, the solver's iterations (0 where the step took the QP's unconstrained optimum,
which met every constraint, and called no solver), and the largest difference of the step's plan
and slack from the raw DAQP solution of the same QP (below). Target: p50 <= 30 us and p99 <= 100
us. The circle's curvature preview is
constant; one more case gives the slip-aware model a preview that varies a little from step to
step, as the node's does (``CASES``), so that the step computes the curvature jumps and the
steady articulation set-points as it does in a deployed loop.

The references, in the same run and on the same QPs, so that a ratio carries the claim on a
machine of any speed and load: the raw solve of the condensed dense QP by DAQP
(``daqp.solve``, the near-limit reference) right after every step, interleaved with it, so
both see the same load; every ``SAMPLE``-th step OSQP set up anew (cold); every
``CVXPY_SAMPLE``-th step the QP as a typical Python user writes it in cvxpy (state and input
variables, dynamics as constraints, problem rebuilt and solved each step). cvxpy and daqp are
optional: a missing one is reported, not an error.
"""

import math
import os
import time

from lhd_smpc import prediction
from lhd_smpc.geometry import wrap_angle
from lhd_smpc.mpc import MpcSettings, SOLVERS
from lhd_smpc.slip import paper_harsh_switching, slip_profile
from lhd_smpc.switching import SwitchingController, SwitchingSettings
from lhd_smpc.vehicle import integrate, steady_state_curvature, VehicleParams
import numpy as np
import osqp
from scipy import sparse

DURATION = 400.0
PERIOD = 0.2
RADIUS = 10.0
SPEED = 2.0
SAMPLE = 10
CVXPY_SAMPLE = 40
TARGET_P50, TARGET_P99 = 30e-6, 100e-6
# (model, relative ripple of the curvature preview): the circle's constant preview for both
# models, and a varying one (as the node's) for the slip-aware model, the only one using it.
CASES = tuple((model, 0.0) for model in prediction.MODELS[::-1]) + (('slip_aware', 1e-3),)


def _errors(state, alpha, beta, definition, params):
    x, y, theta, gamma = state
    e_d = RADIUS - math.hypot(x, y - RADIUS)
    theta_p = math.atan2(y - RADIUS, x) + math.pi / 2
    e_h = wrap_angle(theta + (beta if definition == 'slip_aware' else 0.0) - theta_p)
    e_c = float(steady_state_curvature(gamma, alpha, beta, params)) - 1.0 / RADIUS
    return np.array([e_d, e_h, e_c])


def closed_loop(model, solver='osqp', ripple=0.0):
    """
    Run the scenario; return per-step records, the raw DAQP times and the sampled QPs.

    Each record is ``(mode, step time, iterations, e_d, solved, step CPU time, difference)``,
    the CPU time that of this thread (:func:`time.thread_time`: without the time other
    processes held the core). After every step, outside its time, the same step's QP is solved
    raw by DAQP (its time ``None`` without daqp); ``difference`` is the largest of the step's
    plan and slack less that solution's (``nan`` without daqp). Every ``SAMPLE``-th step's
    ``(mpc, args, u_prev, QP)`` is kept for the other references.

    :param ripple: relative ripple of the curvature preview: 0 gives the circle's constant
        preview; a ripple makes it vary from step to step, as the preview the switching_mpc
        node takes from ``tracking_reference`` does (the curvature of poses), so the slip-aware
        model computes the curvature jumps and the steady articulation set-points every step
    """
    params = VehicleParams()
    definition = 'slip_aware' if model == 'slip_aware' else 'paper'
    controller = SwitchingController(MpcSettings(model=model, error_definition=definition,
                                                 solver=solver),
                                     SwitchingSettings(), params)
    slip = slip_profile(paper_harsh_switching(DURATION))
    state = np.zeros(4)
    n_p = controller.mpc_settings.prediction_horizon
    records, raw, problems = [], [], []
    for k in range(int(round(DURATION / PERIOD))):
        preview = (1.0 + ripple * np.sin(k + np.arange(n_p))) / RADIUS
        alpha, beta = slip(k * PERIOD, state[0], state[1], SPEED * k * PERIOD)
        errors = _errors(state, alpha, beta, definition, params)
        args = (errors, state[3], SPEED, preview, alpha, beta)
        u_prev = controller.u_prev
        cpu = time.thread_time()
        start = time.perf_counter()
        result = controller.step(*args)
        elapsed = time.perf_counter() - start
        cpu = time.thread_time() - cpu
        # The QP this step solved (its mode's MPC, the same data), solved raw right after it.
        mpc = controller.controllers[result.mode - 1]
        problem = mpc.qp(*args, u_prev)
        solved_raw = _optional(_daqp, problem)
        raw.append(None if solved_raw is None else solved_raw[0])
        difference = math.nan
        if solved_raw is not None:
            z = solved_raw[1]
            n_c = result.plan.size
            difference = max(float(np.abs(result.plan - z[:n_c]).max()),
                             float(np.abs(result.slack - z[n_c:]).max()))
        if k % SAMPLE == 0:
            problems.append((mpc, args, u_prev, problem))
        records.append((result.mode, elapsed, result.iterations, errors[0],
                        result.status == 'solved', cpu, difference))
        state, _ = integrate(state, SPEED, result.u, alpha, beta, PERIOD, params)
    return records, raw, problems


def _osqp_cold(problem):
    p, q, a, lower, upper = problem
    start = time.perf_counter()
    solver = osqp.OSQP()
    solver.setup(sparse.triu(sparse.csc_matrix(p), format='csc'), q, sparse.csc_matrix(a),
                 lower, upper, verbose=False, polishing=False, eps_abs=1e-6, eps_rel=1e-6)
    solver.solve(raise_error=False)
    return time.perf_counter() - start


def _daqp(problem):
    import daqp
    p, q, a, lower, upper = problem
    finite = np.maximum(lower, -1e30), np.minimum(upper, 1e30)
    start = time.perf_counter()
    z = daqp.solve(p, q, a, finite[1], finite[0])[0]
    return time.perf_counter() - start, z


def _cvxpy(mpc, args, u_prev):
    """Solve the step as a typical cvxpy user: variables, dynamics, rebuilt each step."""
    import cvxpy as cp
    errors, gamma, speed, preview, alpha, beta = args
    s, m, vp = mpc.settings, mpc.model, mpc.params
    n_p, n_c = s.prediction_horizon, s.control_horizon
    start = time.perf_counter()
    affine = m.affine_terms(preview, alpha, beta, speed)
    reference = m.reference(beta)
    setpoint = m.input_setpoint(preview, alpha, beta)
    x = cp.Variable((n_p + 1, 4))
    u = cp.Variable(n_p)
    eps = cp.Variable(3, nonneg=True)
    constraints = [x[0] == m.initial_state(errors, gamma)]
    cost = 0
    for k in range(n_p):
        constraints.append(x[k + 1] == m.a_d @ x[k] + m.b_d * u[k] + affine[k])
        constraints += [cp.abs(x[k + 1, :3]) <= np.array(s.error_bounds) + eps,
                        x[k + 1, 3] <= vp.gamma_max, x[k + 1, 3] >= vp.gamma_min,
                        cp.abs(u[k]) <= vp.gamma_rate_max]
        if k >= n_c:
            constraints.append(u[k] == u[n_c - 1])
        cost += cp.sum(cp.multiply(np.array(s.q_weights),
                                   cp.square(x[k + 1, :3] - reference)))
        cost += s.n_weight * cp.square(u[k] - setpoint[k])
    cost += s.r_weight * (cp.square(u[0] - u_prev) + cp.sum_squares(cp.diff(u[:n_c])))
    cost += s.slack_weight * cp.sum_squares(eps) + s.slack_linear_weight * cp.sum(eps)
    cp.Problem(cp.Minimize(cost), constraints).solve(solver=cp.OSQP, eps_abs=1e-6,
                                                     eps_rel=1e-6, polish=False)
    return time.perf_counter() - start


def _optional(function, *args):
    try:
        return function(*args)
    except ImportError:
        return None


def _us(values, q):
    return f'{np.percentile(values, q) * 1e6:.0f}'


def _solvers():
    try:
        import daqp  # noqa: F401
    except ImportError:
        return ('osqp',)
    return SOLVERS


def _percentiles(values):
    """Return ``(p50, p99)`` of ``values`` [s], or ``None`` when any is missing."""
    if not values or any(value is None for value in values):
        return None
    return tuple(np.percentile(values, (50.0, 99.0)))


def _cell(figures, reference=None):
    """``p50 / p99`` in us, with ``(ratio to reference p50)`` when given; 'not installed'."""
    if figures is None:
        return 'not installed'
    text = f'{figures[0] * 1e6:.0f} / {figures[1] * 1e6:.0f}'
    if reference is not None:
        text += f' ({figures[0] / reference[0]:.1f}x)'
    return text


def _met(figures):
    """Say whether ``(p50, p99)`` meet the targets."""
    if figures is None:
        return 'n/a'
    return ', '.join(f'{name} {"yes" if value <= target else "no"}' for name, value, target in
                     (('p50', figures[0], TARGET_P50), ('p99', figures[1], TARGET_P99)))


def main():
    """Print the latency table and the comparison with the references, the targets beside."""
    print(f'Closed loop: paper circle R {RADIUS:g} m, v {SPEED:g} m/s, {DURATION:g} s '
          f'({int(DURATION / PERIOD)} steps), harsh switching slip, N_p 10, N_c 5; this machine '
          f'({os.cpu_count()} cores, load average '
          f'{", ".join(f"{v:.2f}" for v in os.getloadavg())} at the start). Target for the '
          f'whole step: p50 <= {TARGET_P50 * 1e6:.0f} us, p99 <= {TARGET_P99 * 1e6:.0f} us.\n')
    print('| model | solver | mode | steps | p50 [us] | p99 [us] | max [us] '
          '| iterations p50 / p99 | solved | RMS e_d [m] | steps without a solver call '
          '| plan less the raw DAQP solution, largest |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|')
    comparisons = {}
    for model, ripple in CASES:
        steps, raw, cpu = {}, {}, {}
        if ripple:
            model = f'{model}, preview varying {ripple:g}'
        for solver in _solvers():
            records, raw[solver], problems = closed_loop(model.split(',')[0], solver, ripple)
            modes = np.array([r[0] for r in records])
            times = np.array([r[1] for r in records])
            iterations = np.array([r[2] for r in records])
            lateral = np.array([r[3] for r in records])
            solved = np.array([r[4] for r in records])
            difference = np.array([r[6] for r in records])
            rms = math.sqrt(np.mean(lateral[25:] ** 2))
            for mode in sorted(set(modes)) + ['all']:
                pick = modes == mode if mode != 'all' else np.ones(len(modes), bool)
                print(f'| {model} | {solver} | {mode} | {pick.sum()} | {_us(times[pick], 50)} | '
                      f'{_us(times[pick], 99)} | {times[pick].max() * 1e6:.0f} | '
                      f'{np.percentile(iterations[pick], 50):.0f} / '
                      f'{np.percentile(iterations[pick], 99):.0f} | '
                      f'{solved[pick].sum()}/{pick.sum()} | '
                      f'{rms if mode == "all" else "":{".4f" if mode == "all" else ""}} | '
                      f'{np.count_nonzero(iterations[pick] == 0)}/{pick.sum()} | '
                      f'{difference[pick].max():.1e} |')
            steps[solver] = times
            cpu[solver] = np.array([r[5] for r in records])
        cold = [_osqp_cold(problem) for _, _, _, problem in problems]
        cvx = [_optional(_cvxpy, mpc, args, u_prev)
               for mpc, args, u_prev, _ in problems[::CVXPY_SAMPLE // SAMPLE]]
        comparisons[model] = (steps, raw, cold, cvx, cpu)
    print('\nThe whole step against the references in the same run, p50 / p99 [us]; in brackets '
          'the p50 as a multiple of the raw DAQP solve of the same QPs, interleaved with the '
          f'steps of that run (OSQP cold: every {SAMPLE}th step; cvxpy: every {CVXPY_SAMPLE}th). '
          "The step's CPU time is that of its thread: the wall time less the time other "
          'processes held the core.\n')
    print('| model | step, solver: daqp | target p50 / p99 | met | its CPU time (met) '
          '| DAQP raw dense solve | step, solver: osqp | OSQP set up each step '
          '| cvxpy, rebuilt each step |')
    print('|---|---|---|---|---|---|---|---|---|')
    for model, (steps, raw, cold, cvx, cpu) in comparisons.items():
        reference = _percentiles(raw.get('daqp', []))
        step = _percentiles(list(steps.get('daqp', [])))
        step_cpu = _percentiles(list(cpu.get('daqp', [])))
        osqp_step = _cell(_percentiles(list(steps['osqp'])), _percentiles(raw['osqp']))
        print(f'| {model} | {_cell(step, reference)} | {TARGET_P50 * 1e6:.0f} / '
              f'{TARGET_P99 * 1e6:.0f} | {_met(step)} | {_cell(step_cpu)} ({_met(step_cpu)}) '
              f'| {_cell(reference, reference)} | {osqp_step} | '
              f'{_cell(_percentiles(cold), reference)} | {_cell(_percentiles(cvx), reference)} |')
