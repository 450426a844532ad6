"""
The two QP solvers of the MPC, set up once per build and solved on the step's vectors.

OSQP (ADMM, sparse) warm-starts from the shifted previous solution and, after a switch of
builds, from the dual of the last solve; in the hot path it is called through its extension
object (the same solver without the wrapper's per-call overhead). DAQP (PyPI ``daqp``, a dense
dual active-set solver) starts from the active set of its last solve; in the hot path it is
called through the C functions of its extension (:class:`DaqpSolver`). Both take the QP of
:class:`lhd_smpc.condensed_qp.CondensedQp` in OSQP's form ``min z' P z / 2 + q' z`` subject to
``l <= A z <= u``, and return ``(status, status value, iterations, z, accepted)``.

Before DAQP, a step with DAQP tries the QP's unconstrained optimum
(:func:`unconstrained_minimiser_map`, :meth:`lhd_smpc.condensed_qp.CondensedQp.unconstrained`):
on a strictly convex QP a minimiser of the cost that satisfies every constraint is the optimum,
exactly, so DAQP is called only when one would be violated.
"""

import ctypes

import numpy as np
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
# daqp_update_ldp's mask: the linear cost (DAQP_UPDATE_v) and the bounds (DAQP_UPDATE_d).
_DAQP_UPDATE_COST_AND_BOUNDS = 4 | 8
# daqp.Model's C fields after the object header: the workspace pointer, then its DAQPProblem
# (int n, m, ms; double *H, *f, *A, *bupper, *blower; ...), as its Cython source declares.
_MODEL_WORK, _MODEL_PROBLEM = 16, 24
_PROBLEM_F, _PROBLEM_BUPPER, _PROBLEM_BLOWER = 24, 40, 48
_PROBLEM_END = 80
# The largest condition number of a Hessian whose unconstrained minimiser is used: beyond it the
# map's rounding (condition number x 1e-16) could reach the 1e-9 to which the shortcut's step
# gives DAQP's optimum of the same QP.
MAX_CONDITION = 1e6


class _DaqpResult(ctypes.Structure):
    """DAQP's ``DAQPResult`` (api.h), with room to spare should a version append fields."""

    _fields_ = [('x', ctypes.c_void_p), ('lam', ctypes.c_void_p), ('fval', ctypes.c_double),
                ('soft_slack', ctypes.c_double), ('exitflag', ctypes.c_int),
                ('iter', ctypes.c_int), ('nodes', ctypes.c_int),
                ('solve_time', ctypes.c_double), ('setup_time', ctypes.c_double),
                ('spare', ctypes.c_char * 256)]


_daqp_functions = []


def _daqp_c_functions(daqp):
    """Return ``(daqp_update_ldp, daqp_solve)`` of the daqp extension, or ``None``."""
    if not _daqp_functions:
        try:
            library = ctypes.CDLL(daqp.__file__)
            update, solve = library.daqp_update_ldp, library.daqp_solve
        except (AttributeError, OSError, TypeError):
            _daqp_functions.append(None)
        else:
            update.argtypes = (ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p)
            update.restype = ctypes.c_int
            solve.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
            solve.restype = None
            _daqp_functions.append((update, solve))
    return _daqp_functions[0]


def unconstrained_minimiser_map(hessian, linear):
    """
    Return ``-H^-1 L``: the map of the step data to the minimiser of ``z' H z / 2 + (L t)' z``.

    By the Cholesky factor of ``H``, so only for a positive definite ``H``; ``None`` (then every
    step goes to the solver) when ``H`` is not, is worse conditioned than
    :data:`MAX_CONDITION`, or the map is not finite.

    :param hessian: (n, n) symmetric
    :param linear: (n, k): the linear cost is ``linear @ theta``
    """
    try:
        factor = np.linalg.cholesky(hessian)
    except np.linalg.LinAlgError:
        return None
    eigenvalues = np.linalg.eigvalsh(hessian)
    if not eigenvalues[0] > 0.0 or eigenvalues[-1] > MAX_CONDITION * eigenvalues[0]:
        return None
    minimiser = -np.linalg.solve(factor.T, np.linalg.solve(factor, linear))
    return minimiser if np.all(np.isfinite(minimiser)) else None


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

    The build's buffers ``q``, ``l``, ``u`` (:class:`lhd_smpc.condensed_qp.CondensedQp`) are
    the ones DAQP reads: after the first solve through ``daqp.Model`` has pointed its problem
    at them, a step that passes them calls DAQP's C functions ``daqp_update_ldp`` and
    ``daqp_solve`` on the model's workspace (``fast``), which is what ``Model.update`` and
    ``Model.solve`` call, without their conversions, copies and info dict (about half of the
    time). The C path is taken only when the model's fields are where its Cython source puts
    them (the problem's sizes and the three buffer addresses match) and a second solve of the
    first solved QP through it gives the wrapper's exit flag and solution; otherwise, and with
    ``fast=False``, every step goes through ``daqp.Model``.

    :param qp: :class:`lhd_smpc.condensed_qp.CondensedQp`
    :param settings: :class:`lhd_smpc.mpc.MpcSettings` (tolerance, iteration limit)
    :param fast: call DAQP's C functions in the hot path when they check out
    :raises ValueError: the daqp package is not installed, or DAQP refuses the QP
    """

    def __init__(self, qp, settings, fast=True):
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
        self._buffers = (qp.q, qp.lower, qp.upper)
        self._functions = _daqp_c_functions(daqp) if fast else None
        # (update, solve, work, problem, result pointer, result, x) once checked
        self._c = None
        self._lam = None  # the C path's dual, which DAQP writes

    def solve(self, q, lower, upper):
        """Return ``(status, exit flag, iterations, z, accepted)``; ``z`` is new each solve."""
        c = self._c
        buffers = self._buffers
        if c is not None and q is buffers[0] and lower is buffers[1] and upper is buffers[2]:
            update, solve, work, problem, pointer, result, x = c
            update(_DAQP_UPDATE_COST_AND_BOUNDS, work, problem)
            solve(pointer, work)
            flag, iterations, z = result.exitflag, result.iter, x.copy()
        else:
            self._update(None, q, None, upper, lower)  # H, f, A, bupper, blower
            z, _, flag, info = self._solve()
            iterations = info['iterations']
            if q is buffers[0] and lower is buffers[1] and upper is buffers[2]:
                if self._functions is not None and flag == 1:
                    self._c = self._check_c_path(z, flag)
            else:  # the model reads other arrays now
                self._c = None
        status = DAQP_STATUS.get(flag) or f'exit flag {flag}'
        return status, flag, iterations, z, flag == 1

    def _check_c_path(self, z, flag):
        """
        Return the C path (:attr:`_c`), or ``None`` (then never again).

        Called right after a solve through ``daqp.Model`` on the build's buffers: the model's
        problem must hold their sizes and addresses, and solving the same QP again through the
        C functions (from the optimal active set just found, which it keeps) must give the same
        exit flag and solution.
        """
        model = self.model
        base = id(model)
        if type(model).__basicsize__ < _MODEL_PROBLEM + _PROBLEM_END:
            self._functions = None
            return None
        q, lower, upper = self._buffers
        problem = base + _MODEL_PROBLEM
        sizes = [ctypes.c_int.from_address(problem + 4 * k).value for k in range(3)]
        addresses = [ctypes.c_void_p.from_address(problem + offset).value
                     for offset in (_PROBLEM_F, _PROBLEM_BUPPER, _PROBLEM_BLOWER)]
        if sizes != [q.size, lower.size, q.size] or addresses != [
                q.ctypes.data, upper.ctypes.data, lower.ctypes.data]:
            self._functions = None
            return None
        work = ctypes.c_void_p.from_address(base + _MODEL_WORK).value
        # The workspace's first field is the problem it was set up on.
        if not work or ctypes.c_void_p.from_address(work).value != problem:
            self._functions = None
            return None
        x = np.empty(q.size)
        lam = np.empty(lower.size)
        result = _DaqpResult(x.ctypes.data, lam.ctypes.data)
        update, solve = self._functions
        work, problem, pointer = ctypes.c_void_p(work), ctypes.c_void_p(problem), \
            ctypes.byref(result)
        update(_DAQP_UPDATE_COST_AND_BOUNDS, work, problem)
        solve(pointer, work)
        if result.exitflag != flag or not np.array_equal(x, z):
            self._functions = None
            return None
        self._lam = lam
        return update, solve, work, problem, pointer, result, x
