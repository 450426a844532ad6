"""
The condensed QP of one MPC build and the map of a step's data to it (Nayl et al., eq. 22).

Decision ``z = [u_0..u_{Nc-1}, eps_d, eps_h, eps_c]``: the articulation rates of the control
horizon (the last one held up to ``N_p``) and one slack per error bound. Cost (eq. 22 with
``N_w = 1``; its input set-point sum runs over the ``N_p`` inputs that act within the horizon,
``n = 0..N_p-1``, where the paper writes ``n = N_w..N_p``):

``J = sum_{n=1}^{Np} (y_n - r_n)' Q (y_n - r_n) + sum_{n=0}^{Nc-1} R du_n^2
+ sum_{n=0}^{Np-1} N (u_n - s_n)^2 + sum_j (rho_2 eps_j^2 + rho_1 eps_j)``

with ``y = [e_d, e_h, e_c]``, ``du_0 = u_0 - u_prev`` (the step from the last applied input) and
the set-points ``r``, ``s`` of :class:`lhd_smpc.prediction.ErrorModel`. Constraints: the rate
bound ``|u_n| <= u_max``; the articulation bound ``gamma_min <= gamma_n <= gamma_max`` for
``n = 1..Np`` (hard; where the measured ``gamma_0`` lies so far out that the bound is out of
reach, it is moved to the nearest reachable value, so the QP stays feasible); the error bounds
``|y_n| <= e_max + eps`` (soft, ``eps >= 0``), so the QP is always feasible.

Constraint rows, in the order DAQP takes them (simple bounds first): the rate bounds, the
slacks ``eps >= 0``, the articulation bounds, ``y_n - eps <= e_max`` and ``y_n + eps >= -e_max``.
Both solvers get the same QP, the soft error bounds as the explicit slacks above.

Everything that depends only on the build (speed, settings, vehicle, the mode's slip) is
computed once here. ``q``, ``l``, ``u`` and the free response are linear in the step's data
``theta`` (``x_0``, the curvature preview, the steady articulations, ``u_prev``, the drift), so
one precomputed matrix gives them all in one product, written into an array allocated with the
build (:meth:`CondensedQp.evaluate`): a step allocates nothing for its QP. The differences of
the preview (the curvature jumps) and of the steady articulations (the input set-points) are
columns of that matrix too, so a step writes the preview and ``gamma*`` as they are.

So are the minimiser of the cost with the slacks at zero, ``u* = -H_uu^-1 q_u``, the margins of
every finite bound there and the predicted states of the plan ``u*``: where every margin is
``>= 0``, ``[u*, 0]`` is the QP's optimum exactly (:meth:`CondensedQp.unconstrained`), and the
step needs neither ``q``, ``l``, ``u`` nor a solver.
"""

import struct

from lhd_smpc import prediction, qp_solvers, vehicle
import numpy as np

#: The bound OSQP and DAQP take as "none".
OSQP_INFINITY = 1e30


class CondensedQp:
    """
    The QP of one build: Hessian, constraint matrix and the step map, with their buffers.

    :param settings: :class:`lhd_smpc.mpc.MpcSettings`
    :param params: :class:`lhd_smpc.vehicle.VehicleParams`
    :param model: the build's :class:`lhd_smpc.prediction.ErrorModel`
    """

    def __init__(self, settings, params, model):
        s = self.settings = settings
        self.params = params
        self.model = model
        n_p, n_c = s.prediction_horizon, s.control_horizon
        cond = model.condensed
        n_x = self.n_x = model.state_size
        n_y = prediction.OUTPUT_SIZE
        outputs = np.zeros((n_p * n_y, n_p * n_x))
        for k in range(n_p):
            outputs[n_y * k:n_y * k + n_y, n_x * k:n_x * k + n_y] = np.eye(n_y)
        gammas = np.zeros((n_p, n_p * n_x))
        gammas[np.arange(n_p), n_x * np.arange(n_p) + prediction.GAMMA] = 1.0
        f = outputs @ cond.gamma                                  # (3 N_p, N_c)
        q_bar = np.kron(np.eye(n_p), np.diag(s.q_weights))
        diff = np.eye(n_c) - np.eye(n_c, k=-1)
        mapping = prediction.input_map(n_p, n_c)
        hessian = 2.0 * (f.T @ q_bar @ f + s.r_weight * diff.T @ diff
                         + s.n_weight * mapping.T @ mapping)
        n_z = n_c + n_y
        p = np.zeros((n_z, n_z))
        p[:n_c, :n_c] = hessian
        p[n_c:, n_c:] = 2.0 * s.slack_weight * np.eye(n_y)
        # Constraints: rate bounds, slack >= 0, articulation bounds, soft error bounds.
        g = gammas @ cond.gamma                                   # (N_p, N_c)
        slack_columns = np.kron(np.ones((n_p, 1)), np.eye(n_y))
        a = np.vstack((np.eye(n_z), np.hstack((g, np.zeros((n_p, n_y)))),
                       np.hstack((f, -slack_columns)), np.hstack((f, slack_columns))))
        m = a.shape[0]
        self.rows = {'rate': slice(0, n_c), 'slack': slice(n_c, n_z),
                     'gamma': slice(n_z, n_z + n_p),
                     'upper': slice(n_z + n_p, n_z + (1 + n_y) * n_p),
                     'lower': slice(n_z + (1 + n_y) * n_p, m)}
        self.f = f
        self.g = g
        self.mapping = mapping
        self.hessian = p
        self.constraints = a
        # The predicted states x_0..x_Np of a plan: x_0 and the free response plus this.
        self.plan_states = np.vstack((np.zeros((n_x, n_c)), cond.gamma))
        self._step_map(f, q_bar, diff, mapping, outputs, gammas, n_z, m)
        self.reach = s.control_period * params.gamma_rate_max * np.arange(1, n_p + 1)
        self.first_reach = float(self.reach[0])
        #: The general constraints (all rows after the simple bounds), as DAQP takes them.
        self.general = np.ascontiguousarray(a[n_z:])
        # The buffers of one step: theta in; [q, l, u, x_0..x_Np free] out (views of it).
        self.theta = np.zeros(self.theta_size)
        self.theta[-1] = 1.0
        self.values = np.empty(self.step.shape[0])
        self.q, self.lower, self.upper, self.states = (self.values[part]
                                                       for part in self.slices)
        self.gamma_free = self.states[n_x + prediction.GAMMA::n_x]
        # theta's doubles, for Python floats to be written into (:meth:`_load`): x_0's errors
        # and gamma, the preview, gamma* and u_prev by struct, single values by index.
        self._theta_bytes = memoryview(self.theta)
        self._pack_state = struct.Struct(f'{prediction.STATE_SIZE}d').pack_into
        self._pack_varying = struct.Struct(f'{n_p * 2 + 1}d').pack_into
        self._varying_offset = self._varying.start * self.theta.itemsize
        self._varied = False  # the last step wrote a preview and steady articulations

    def _step_map(self, f, q_bar, diff, mapping, outputs, gammas, n_z, m):
        """
        Build the matrix that maps the step's data ``theta`` to ``[q, l, u, x_0..x_Np]``.

        ``theta = [x_0, kappa_0..kappa_{Np-1}, gamma*_0..gamma*_{Np-1}, u_prev, v beta_hat,
        beta_hat, 1]`` (``x_0`` of 4 states, 5 with a lag) with the curvature preview and its
        steady articulations; their columns are those of the curvature jumps
        ``kappa_k+1 - kappa_k`` and of the set-points ``s_k = (gamma*_k+1 - gamma*_k) / T_s``
        (eq. 22) times the difference matrix. The drift, the preview and the steady
        articulations have zero columns where the model has no such term
        (:meth:`lhd_smpc.prediction.ErrorModel.step_terms` gives the same terms one by one).
        """
        s, model, params = self.settings, self.model, self.params
        cond = model.condensed
        n_p, n_c = s.prediction_horizon, s.control_horizon
        n_x, n_y = self.n_x, prediction.OUTPUT_SIZE
        # The preview, gamma* and u_prev side by side: a step writes them at once.
        preview = slice(n_x, n_x + n_p)
        steady = slice(n_x + n_p, n_x + 2 * n_p)
        u_prev = n_x + 2 * n_p
        drift, ref, one = u_prev + 1, u_prev + 2, u_prev + 3
        n_theta = one + 1
        # The differences x_k+1 - x_k, k = 0..N_p - 2, of N_p values.
        difference = np.eye(n_p - 1, n_p, k=1) - np.eye(n_p - 1, n_p)
        # The stacked affine terms c_0..c_{Np-1} of theta (prediction.ErrorModel.step_terms).
        affine = np.zeros((n_p * n_x, n_theta))
        slip_aware = s.model == 'slip_aware'
        if slip_aware:
            steps = np.arange(n_p - 1)
            jumps = np.zeros((n_p * n_x, n_p - 1))
            jumps[n_x * steps + prediction.E_C, steps] = -1.0
            affine[:, preview] = jumps @ difference
            if s.error_definition == 'paper':
                affine[:, drift] = np.tile(model.e_d[:, prediction.E_D], n_p)
        free = np.zeros((n_p * n_x, n_theta))
        free[:, :n_x] = cond.phi
        free += cond.lam @ affine
        out = outputs @ free                                      # (3 N_p, n_theta)
        h_free = 2.0 * f.T @ q_bar
        linear = h_free @ out
        if slip_aware and s.error_definition == 'paper':
            # r = [0, -beta_hat, 0]: the output minus r adds beta_hat to every e_h.
            linear[:, ref] = h_free @ np.tile(np.eye(n_y)[prediction.E_H], n_p)
        linear[:, u_prev] = -2.0 * s.r_weight * diff.T[:, 0]
        if slip_aware:
            setpoints = -2.0 * s.n_weight * mapping.T[:, :n_p - 1]
            linear[:, steady] = setpoints @ difference / s.control_period
        gamma_free = gammas @ free
        rows = self.rows
        step = np.zeros((n_z + 2 * m + (n_p + 1) * n_x, n_theta))
        q, lower, upper = step[:n_z], step[n_z:n_z + m], step[n_z + m:n_z + 2 * m]
        q[:n_c] = linear
        q[n_c:, one] = s.slack_linear_weight
        u_max = params.gamma_rate_max
        lower[rows['rate'], one], upper[rows['rate'], one] = -u_max, u_max
        upper[rows['slack'], one] = OSQP_INFINITY
        lower[rows['gamma']] = -gamma_free
        upper[rows['gamma']] = -gamma_free
        lower[rows['gamma'], one] += params.gamma_min
        upper[rows['gamma'], one] += params.gamma_max
        bounds = np.tile(np.asarray(s.error_bounds), n_p)
        upper[rows['upper']] = -out
        upper[rows['upper'], one] += bounds
        lower[rows['upper'], one] = -OSQP_INFINITY
        lower[rows['lower']] = -out
        lower[rows['lower'], one] -= bounds
        upper[rows['lower'], one] = OSQP_INFINITY
        states = step[n_z + 2 * m:]
        states[:n_x, :n_x] = np.eye(n_x)
        states[n_x:] = free
        self.step = step
        self.theta_size = n_theta
        self.slices = (slice(0, n_z), slice(n_z, n_z + m), slice(n_z + m, n_z + 2 * m),
                       slice(n_z + 2 * m, None))
        self._optimum_map = self.optimum_parts = None
        # The unconstrained optimum first is the DAQP step's (OSQP solves every step).
        optimum = self._optimum_rows(q, lower, upper) if s.solver == 'daqp' else None
        if optimum is not None:
            # One product gives [u*, the slacks (zero rows), x_0..x_Np of the plan u*, the
            # margins] into a new array, whose parts the step's result holds as views.
            plan_states = states + self.plan_states @ optimum[:n_c]
            self._optimum_map = np.vstack((optimum[:n_c], np.zeros((n_y, n_theta)),
                                           plan_states, optimum[n_c:]))
            self.optimum_parts = (slice(0, n_c), slice(n_c, n_z),
                                  slice(n_z, n_z + plan_states.shape[0]))
            self._margins = slice(n_z + plan_states.shape[0], None)
        self._drift, self._ref, self._u_prev = drift, ref, u_prev
        self._varying = slice(n_x, u_prev + 1)  # the preview, gamma* and u_prev
        self.slip_aware = slip_aware
        # The drift and r columns are zero but for the body heading error (error_definition
        # 'paper'): a step then need not write them.
        self._drift_used = slip_aware and s.error_definition == 'paper'

    def _optimum_rows(self, q, lower, upper):
        """
        Return the rows that map ``theta`` to the unconstrained optimum and its margins.

        With every slack at its bound 0 and no other constraint active, the optimum of the QP is
        the minimiser of its cost over the rates, ``u* = -H_uu^-1 q_u`` (``H_uu`` the rates'
        block of the Hessian, which has no term coupling rates and slacks), linear in
        ``theta`` as ``q_u`` is; the multipliers of ``eps >= 0`` are then ``rho_1 >= 0``
        (the slacks' cost gradient at 0), so ``u*`` is the optimum of the QP exactly when it
        satisfies every constraint. The margins are ``u_i - a_i z*`` and ``a_i z* - l_i`` of
        every finite bound (the rate, articulation and error rows; ``eps = 0`` meets its own
        bounds), linear in ``theta`` too. ``None`` where the Hessian's block is not positive
        definite or ill conditioned (:func:`lhd_smpc.qp_solvers.unconstrained_minimiser_map`).

        :return: ``(N_c + margins, n_theta)``: ``u*``, then the margins
        """
        n_c = self.settings.control_horizon
        minimiser = qp_solvers.unconstrained_minimiser_map(self.hessian[:n_c, :n_c], q[:n_c])
        if minimiser is None:
            return None
        rows = self.rows
        rates = self.constraints[:, :n_c]
        finite_upper = np.r_[rows['rate'], rows['gamma'], rows['upper']]
        finite_lower = np.r_[rows['rate'], rows['gamma'], rows['lower']]
        return np.vstack((minimiser, upper[finite_upper] - rates[finite_upper] @ minimiser,
                          rates[finite_lower] @ minimiser - lower[finite_lower]))

    def at_rest(self):
        """Return copies of ``(q, l, u)`` of the zero step data, to set a solver up with."""
        theta = np.zeros(self.theta_size)
        theta[-1] = 1.0
        values = self.step @ theta
        return tuple(values[part].copy() for part in self.slices[:3])

    def evaluate(self, errors, gamma, x0, speed, curvature_preview, alpha_hat, beta_hat,
                 u_prev):
        """
        Return ``(q, l, u, x_0..x_Np free)`` of one step's checked data.

        :param errors: ``[e_d, e_h, e_c]`` (a list of Python floats, or an array)
        :param gamma: the measured articulation
        :param x0: the initial state when it is not ``[errors, gamma]`` (a lag's rate, or a
            state predicted through the dead time; its ``gamma`` is the one the bounds act on),
            else ``None``
        :param curvature_preview: the ``N_p`` curvatures (a list of Python floats, or an
            array)
        :return: views of the build's buffer, valid until its next step
        """
        gamma = self._load(errors, gamma, x0, speed, curvature_preview, alpha_hat, beta_hat,
                           u_prev)
        self.step.dot(self.theta, self.values)
        self._reach_bound(gamma)
        return self.q, self.lower, self.upper, self.states

    def unconstrained(self, errors, gamma, x0, speed, curvature_preview, alpha_hat, beta_hat,
                      u_prev):
        """
        Return a new array holding ``[u*, 0]`` if it is the QP's optimum, else ``None``.

        The array's parts (:attr:`optimum_parts`, slices): ``u*`` (:meth:`_optimum_rows`: the
        rates ``u_0..u_{Nc-1}``), the slacks (0) and the predicted states ``x_0..x_Np`` of the
        plan ``u*``, (N_p + 1) n_x values; then the margins. Returned when every margin is
        ``>= 0`` (none at all violated: a point that violates a bound within the solver's
        tolerance is the solver's to judge) and the articulation bound is the build's (within
        reach). Otherwise ``None``, and the build's :attr:`q`, :attr:`lower`, :attr:`upper` and
        :attr:`states` hold the step's QP, as :meth:`evaluate` returns them. The arguments are
        those of :meth:`evaluate`.
        """
        gamma = self._load(errors, gamma, x0, speed, curvature_preview, alpha_hat, beta_hat,
                           u_prev)
        theta = self.theta
        if self._optimum_map is not None and self._bound_reached(gamma):
            optimum = self._optimum_map.dot(theta)
            margins = optimum[self._margins]
            if margins.item(margins.argmin()) >= 0.0:  # False on a NaN (argmin finds it)
                return optimum
        self.step.dot(theta, self.values)
        self._reach_bound(gamma)
        return None

    def _bound_reached(self, gamma):
        """Return whether the articulation bound is within reach of ``gamma`` (not moved)."""
        params, reach = self.params, self.first_reach
        return params.gamma_min - reach < gamma < params.gamma_max + reach

    def _reach_bound(self, gamma):
        """Move the hard articulation bound to the nearest reachable value if out of reach."""
        if not self._bound_reached(gamma):
            params, rows = self.params, self.rows['gamma']
            self.lower[rows] = np.minimum(params.gamma_min, gamma + self.reach) - self.gamma_free
            self.upper[rows] = np.maximum(params.gamma_max, gamma - self.reach) - self.gamma_free

    def _load(self, errors, gamma, x0, speed, curvature_preview, alpha_hat, beta_hat, u_prev):
        """
        Write the step's data into :attr:`theta`; return the ``gamma`` the bounds act on.

        ``errors`` and ``curvature_preview`` as :func:`lhd_smpc.mpc.step_inputs` returns them
        (lists of Python floats) or as arrays. The values go through a memoryview of theta
        (Python floats straight into its doubles, no numpy call for a few of them).
        """
        view = self._theta_bytes
        if x0 is None:
            self._pack_state(view, 0, *errors, gamma)
            if self.n_x > prediction.STATE_SIZE:
                view[prediction.RATE] = 0.0
        else:
            self.theta[:self.n_x] = x0
            gamma = float(x0[prediction.GAMMA])
        if self.slip_aware:
            values = curvature_preview
            if type(values) is not list:
                values = values.tolist()
            # Not every value equal to the first (on Python floats: faster for a few values).
            if values.count(values[0]) < len(values):
                # gamma* on Python floats: for the dozen curvatures of a preview several times
                # faster than numpy.
                gamma_star = vehicle.steady_articulations(values, alpha_hat, beta_hat,
                                                          self.params)
                self._pack_varying(view, self._varying_offset, *values, *gamma_star, u_prev)
                self._varied = True
            else:
                if self._varied:
                    self.theta[self._varying] = 0.0
                    self._varied = False
                view[self._u_prev] = u_prev
            if self._drift_used:
                view[self._drift] = speed * beta_hat
                view[self._ref] = beta_hat
        else:
            view[self._u_prev] = u_prev
        return gamma
