"""
The two QP solvers of the MPC, set up once per build and solved on the step's vectors.

OSQP (ADMM, sparse) warm-starts from the shifted previous solution and, after a switch of
builds, from the dual of the last solve; in the hot path it is called through its extension
object (the same solver without the wrapper's per-call overhead). DAQP (PyPI ``daqp``, a dense
dual active-set solver) starts from the active set of its last solve. Both take the QP of
:class:`lhd_smpc.condensed_qp.CondensedQp` in OSQP's form ``min z' P z / 2 + q' z`` subject to
``l <= A z <= u``, and return ``(status, status value, iterations, z, accepted)``.
"""

import osqp
from scipy import sparse

ACCEPTED_STATUS = int(osqp.SolverStatus.OSQP_SOLVED)
INACCURATE_STATUS = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
# The status of a step whose data OSQP refused (update_data_vec's exit flag).
REFUSED_STATUS = 'data refused'
# DAQP's exit flags, in the words OSQP uses where they mean the same.
DAQP_STATUS = {1: 'solved', 2: 'solved (soft constraints violated)', -1: 'primal infeasible',
               -2: 'cycling', -3: 'unbounded', -4: 'maximum iterations reached',
               -5: 'non convex', -6: 'overdetermined initial active set'}
_RAW_METHODS = ('update_data_vec', 'warm_start', 'solve', 'info', 'solution')


def setup_osqp(qp, settings, fast=True):
    """
    Set up OSQP on the QP of a build; return ``(solver, raw)``.

    :param qp: :class:`lhd_smpc.condensed_qp.CondensedQp`
    :param settings: :class:`lhd_smpc.mpc.MpcSettings` (tolerance, iteration limit)
    :param fast: also return the extension object behind ``osqp.OSQP`` (``raw``; ``None``
        when ``False`` or when this osqp has none), which :func:`solve_osqp` then calls
    """
    q, lower, upper = qp.at_rest()
    solver = osqp.OSQP()
    solver.setup(sparse.triu(sparse.csc_matrix(qp.hessian), format='csc'), q,
                 sparse.csc_matrix(qp.constraints), lower, upper, verbose=False,
                 polishing=False, warm_starting=True, eps_abs=settings.solver_tolerance,
                 eps_rel=settings.solver_tolerance, max_iter=settings.max_iterations,
                 check_termination=5)
    raw = getattr(solver, '_solver', None)
    if not (fast and all(hasattr(raw, name) for name in _RAW_METHODS)):
        raw = None
    return solver, raw


def solve_osqp(solver, raw, q, lower, upper, start, dual, inaccurate_tolerance):
    """
    Solve one step on OSQP; return ``(status, status_val, iterations, z, accepted, y)``.

    :param solver: the ``osqp.OSQP`` of the build (used when ``raw`` is ``None``)
    :param raw: its extension object, or ``None``
    :param start: the primal to warm-start from (``None``: OSQP's own last iterate)
    :param dual: the dual to start from with it (``None``: OSQP's own)
    :param inaccurate_tolerance: a 'solved inaccurate' result is accepted when its primal and
        dual residuals are below this
    :return: ``y`` is the dual of the public API's solve (``None`` on the fast path, where
        ``raw.solution.y`` holds it)
    """
    y = None
    if raw is not None:
        # The extension object behind osqp.OSQP: the same calls without the wrapper's
        # per-call overhead (clipping to OSQP_INFTY, which the bounds already respect,
        # and copying the info into a namespace), about 40 us a step. Unlike the wrapper,
        # it returns update's exit flag: when OSQP refuses the data it keeps the last
        # step's, and solving would repeat the last command as "solved".
        if raw.update_data_vec(q=q, l=lower, u=upper) != 0:
            return REFUSED_STATUS, -1, 0, None, False, None
        if start is not None:
            raw.warm_start(start, dual)
        raw.solve()
        info = raw.info
        z = raw.solution.x
    else:
        solver.update(q=q, l=lower, u=upper)
        if start is not None:
            solver.warm_start(x=start, y=dual)
        result = solver.solve(raise_error=False)
        info = result.info
        z = result.x
        y = result.y
    status_val = info.status_val
    accepted = (status_val == ACCEPTED_STATUS
                or (status_val == INACCURATE_STATUS and info.prim_res <= inaccurate_tolerance
                    and info.dual_res <= inaccurate_tolerance))
    return info.status, status_val, info.iter, z, accepted, y


class DaqpSolver:
    """
    DAQP set up on the QP of a build.

    :param qp: :class:`lhd_smpc.condensed_qp.CondensedQp`
    :param settings: :class:`lhd_smpc.mpc.MpcSettings` (tolerance, iteration limit)
    :raises ValueError: the daqp package is not installed, or DAQP refuses the QP
    """

    def __init__(self, qp, settings):
        try:
            import daqp
        except ImportError:
            raise ValueError("solver: 'daqp' needs the Python package daqp "
                             '(pip install daqp), which is not installed') from None
        q, lower, upper = qp.at_rest()
        model = daqp.Model()
        flag, _ = model.setup(qp.hessian, q, qp.general, upper, lower)
        if flag < 0:
            raise ValueError(f'solver: DAQP refused the QP of this mode (exit flag {flag})')
        model.settings = {'primal_tol': settings.solver_tolerance,
                          'iter_limit': settings.max_iterations}
        self.model = model
        self._update = model.update
        self._solve = model.solve

    def solve(self, q, lower, upper):
        """Return ``(status, exit flag, iterations, z, accepted)``; ``z`` is new each solve."""
        self._update(None, q, None, upper, lower)  # H, f, A, bupper, blower
        z, _, flag, info = self._solve()
        status = DAQP_STATUS.get(flag) or f'exit flag {flag}'
        return status, flag, info['iterations'], z, flag == 1
