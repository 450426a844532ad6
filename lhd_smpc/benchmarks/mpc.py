"""
Benchmark the switching MPC: per-step latency over a closed loop of the paper scenario.

The loop: the paper circle (R = 10 m, v = 2 m/s, T_s = 0.2 s, N_p = 10, N_c = 5) for 400 s
under the paper's "harsh switching" slip (steps between 0.01, 0.03 and 0.07 every 50 s, known
to the controller), plant :func:`lhd_smpc.vehicle.integrate`. One row per model, solver
(``solver: osqp`` and ``daqp``, run one after the other) and mode: the latency of
:meth:`lhd_smpc.switching.SwitchingController.step` (input checks, mode selection, update of
``q``, ``l``, ``u``, warm-started solve, extraction), p50 / p99 / max in microseconds, and the
solver's iterations. Target: p50 <= 30 us and p99 <= 100 us.

Beside it, in the same run and on the same QPs (every ``SAMPLE``-th step): OSQP set up anew
for every step (cold), the QP as a typical Python user writes it in cvxpy (state and input
variables, dynamics as constraints, problem rebuilt and solved each step), and a raw solve of
the condensed dense QP by the dual active-set solver DAQP (the near-limit reference). cvxpy and
daqp are optional: a missing one is reported, not an error.
"""

import math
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


def _errors(state, alpha, beta, definition, params):
    x, y, theta, gamma = state
    e_d = RADIUS - math.hypot(x, y - RADIUS)
    theta_p = math.atan2(y - RADIUS, x) + math.pi / 2
    e_h = wrap_angle(theta + (beta if definition == 'slip_aware' else 0.0) - theta_p)
    e_c = float(steady_state_curvature(gamma, alpha, beta, params)) - 1.0 / RADIUS
    return np.array([e_d, e_h, e_c])


def closed_loop(model, solver='osqp'):
    """Run the scenario; return per-step records and the QPs of every SAMPLE-th step."""
    params = VehicleParams()
    definition = 'slip_aware' if model == 'slip_aware' else 'paper'
    controller = SwitchingController(MpcSettings(model=model, error_definition=definition,
                                                 solver=solver),
                                     SwitchingSettings(), params)
    slip = slip_profile(paper_harsh_switching(DURATION))
    state = np.zeros(4)
    preview = np.full(controller.mpc_settings.prediction_horizon, 1.0 / RADIUS)
    records, problems = [], []
    for k in range(int(round(DURATION / PERIOD))):
        alpha, beta = slip(k * PERIOD, state[0], state[1], SPEED * k * PERIOD)
        errors = _errors(state, alpha, beta, definition, params)
        args = (errors, state[3], SPEED, preview, alpha, beta)
        if k % SAMPLE == 0:
            mpc = controller.controllers[min(controller.mode - 1,
                                             len(controller.controllers) - 1)]
            problems.append((mpc, args, controller.u_prev,
                             mpc.qp(*args, controller.u_prev)))
        start = time.perf_counter()
        result = controller.step(*args)
        elapsed = time.perf_counter() - start
        records.append((result.mode, elapsed, result.iterations, errors[0],
                        result.status == 'solved'))
        state, _ = integrate(state, SPEED, result.u, alpha, beta, PERIOD, params)
    return records, problems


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
    daqp.solve(p, q, a, finite[1], finite[0])
    return time.perf_counter() - start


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


def main():
    """Print the latency table and the comparison with the other formulations."""
    print(f'Closed loop: paper circle R {RADIUS:g} m, v {SPEED:g} m/s, {DURATION:g} s '
          f'({int(DURATION / PERIOD)} steps), harsh switching slip, N_p 10, N_c 5. '
          'Target for the whole step: p50 <= 30 us, p99 <= 100 us.\n')
    print('| model | solver | mode | steps | p50 [us] | p99 [us] | max [us] '
          '| iterations p50 / p99 | solved | RMS e_d [m] |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    comparisons = {}
    for model in prediction.MODELS[::-1]:
        steps = {}
        for solver in _solvers():
            records, problems = closed_loop(model, solver)
            modes = np.array([r[0] for r in records])
            times = np.array([r[1] for r in records])
            iterations = np.array([r[2] for r in records])
            lateral = np.array([r[3] for r in records])
            solved = np.array([r[4] for r in records])
            rms = math.sqrt(np.mean(lateral[25:] ** 2))
            for mode in sorted(set(modes)) + ['all']:
                pick = modes == mode if mode != 'all' else np.ones(len(modes), bool)
                print(f'| {model} | {solver} | {mode} | {pick.sum()} | {_us(times[pick], 50)} | '
                      f'{_us(times[pick], 99)} | {times[pick].max() * 1e6:.0f} | '
                      f'{np.percentile(iterations[pick], 50):.0f} / '
                      f'{np.percentile(iterations[pick], 99):.0f} | '
                      f'{solved[pick].sum()}/{pick.sum()} | '
                      f'{rms if mode == "all" else "":{".4f" if mode == "all" else ""}} |')
            steps[solver] = times
        cold = [_osqp_cold(problem) for _, _, _, problem in problems]
        daqp_times = [_optional(_daqp, problem) for _, _, _, problem in problems]
        cvx = [_optional(_cvxpy, mpc, args, u_prev) for mpc, args, u_prev, _ in problems]
        comparisons[model] = (steps, cold, daqp_times, cvx)
    print(f'\nSame run, same QPs (every {SAMPLE}th step): p50 [us] and, in brackets, how many '
          "times the solver: daqp controller's p50 step it takes:\n")
    print('| model | step, solver: osqp | step, solver: daqp | OSQP set up each step '
          '| cvxpy, rebuilt each step | DAQP raw dense solve |')
    print('|---|---|---|---|---|---|')
    for model, (steps, cold, daqp_times, cvx) in comparisons.items():
        reference = np.median(steps.get('daqp', steps['osqp']))
        cells = []
        for solver in SOLVERS:
            if solver not in steps:
                cells.append('not installed')
                continue
            times = steps[solver]
            cells.append(f'{np.median(times) * 1e6:.0f} ({np.median(times) / reference:.1f}x; '
                         f'p99 {np.percentile(times, 99) * 1e6:.0f})')
        for values in (cold, cvx, daqp_times):
            if any(v is None for v in values):
                cells.append('not installed')
            else:
                other = np.median(values)
                cells.append(f'{other * 1e6:.0f} ({other / reference:.1f}x)')
        print(f'| {model} | ' + ' | '.join(cells) + ' |')
