"""The path-following NMPC's NLP rewritten stage-wise for a structure-exploiting solver (CasADi's ``fatrop``).

The reference NLP of :class:`msv_controller.nmpc.PathFollowingNMPC` (direct multiple shooting, trapezoidal defects
(10.10), piece-wise linear rudder (6.69), dual collision constraints at the stages k = 1..N, Tab. 7.1) couples
the nodes k and k+1 implicitly: the defect ``X_k+1 - X_k - dt/2 (f(X_k, U_k) + f(X_k+1, U_k+1))`` holds X_k+1
and U_k+1 inside ``f``. Fatrop's Riccati recursion needs an OCP in the form

    x_k+1 = F_k(x_k, u_k)            (gap-closing rows, the identity on x_k+1)
    g_k(x_k, u_k) in [lb, ub]        (path rows of stage k)

with the variables ordered ``x_0, u_0, x_1, u_1, ..., x_N`` and the rows ``gap_0, path_0, gap_1, path_1, ...``
(CasADi's ``structure_detection: auto`` reads the stages off the Jacobian's sparsity). The same OCP in that form:

- state of stage k: ``x_k = [X_k (7: vessel state and theta), U_k (the rudder)]``;
- controls of stage k < N: ``u_k = [dU_k, D_k (7), C_k+1]``: the rudder step ``U_k+1 - U_k`` (so the rate bound
  (10.2) becomes a simple bound), the state increment ``D_k = X_k+1 - X_k``, and the dual collision variables and
  slacks of the pose k+1 (all of its obstacle slots);
- path rows of stage k: the implicit trapezoid ``D_k - dt/2 (f(X_k, U_k) + f(X_k + D_k, U_k + dU_k)) = 0`` and
  the collision rows of pose k+1 written on ``X_k + D_k``;
- gap rows (linear): ``X_k+1 = X_k + D_k``, ``U_k+1 = U_k + dU_k``.

At any feasible point ``X_k + D_k = X_k+1``, so both NLPs have the same feasible set, cost and optima (the cost is the
reference one, a sum of per-node terms). The expressions are the reference NLP's own, with its symbols
substituted (nothing of the model or the constraint forms is written twice). :class:`StagewiseSolver` is called
like the reference NLP's solver, with the reference layout, and answers in it.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

N_XE = 7  # augmented vessel state [x, theta]

FATROP_DEFAULTS: dict[str, Any] = {"print_level": 0}


class StagewiseSolver:
    """``fatrop`` on the stage-wise form of a reference NLP (see the module docstring).

    Parameters
    ----------
    name : the CasADi function name
    nlp : the reference NLP ``{"x", "p", "f", "g"}`` with ``x = [X_0, U_0, ..., X_N, U_N, collision variables]``
        (collision variables stage-major, ``n_col`` per stage k = 1..N) and ``g = [defects (N x 7), rudder-rate
        rows (N), collision rows (stage-major, ``n_col_g`` per stage)]``
    N, dt : stages and MPC step; ``du_max`` the rudder-rate bound per step (rad)
    n_col, n_col_g : collision variables and rows per stage
    options : fatrop options (``tol``, ``max_iter``, ...)
    """

    def __init__(self, name: str, nlp: dict[str, Any], N: int, du_max: float, n_col: int, n_col_g: int,
                 options: dict[str, Any] | None = None) -> None:
        w, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        nn = N_XE + 1
        n_core = (N + 1) * nn
        if w.numel() != n_core + N * n_col or g.numel() != N * (N_XE + 1) + N * n_col_g:
            raise ValueError("the reference NLP does not have the stage-wise layout this solver expects")
        self.N, self.n_col, self.n_col_g = N, n_col, n_col_g
        self.n_ref_w, self.n_ref_g = int(w.numel()), int(g.numel())
        xs = [ca.SX.sym(f"x{k}", nn) for k in range(N + 1)]
        du = [ca.SX.sym(f"du{k}", 1) for k in range(N)]
        z = [ca.SX.sym(f"d{k}", N_XE) for k in range(N)]  # D_k = X_k+1 - X_k
        c = [ca.SX.sym(f"c{k}", n_col) for k in range(N)]
        ref_of = ca.vertcat(*xs, *c)  # the reference variables in terms of the stage-wise ones
        n_def = N * N_XE
        off_col = n_def + N
        v: list[ca.SX] = []
        rows: list[ca.SX] = []
        eq: list[bool] = []
        for k in range(N + 1):
            v.append(xs[k])
            if k == N:
                break
            v += [du[k], z[k], c[k]]
            # node k+1 of the reference NLP seen from stage k: X_k+1 -> Z_k, U_k+1 -> U_k + dU_k
            nxt = ca.vertcat(*xs[:k + 1], xs[k][0:N_XE] + z[k], xs[k][N_XE] + du[k], *xs[k + 2:], *c)
            defect = ca.substitute(g[k * N_XE:(k + 1) * N_XE], w, nxt)
            col = ca.substitute(g[off_col + k * n_col_g:off_col + (k + 1) * n_col_g], w, nxt)
            # gap (linear): X_k+1 = X_k + D_k, U_k+1 = U_k + dU_k
            rows += [xs[k + 1][0:N_XE] - xs[k][0:N_XE] - z[k], xs[k + 1][N_XE] - xs[k][N_XE] - du[k]]
            eq += [True] * nn
            rows += [defect, col]
            eq += [True] * N_XE + [False] * n_col_g
        self._v = ca.vertcat(*v)
        self.n_v = int(self._v.numel())
        f_v = ca.substitute(f, w, ref_of)
        g_v = ca.vertcat(*rows)
        self.n_g = int(g_v.numel())
        # index maps: position in v of each reference variable, and of each dU_k / Z_k
        stride = nn + 1 + N_XE + n_col
        start = np.arange(N + 1) * stride
        self._ix = (start[:, None] + np.arange(nn)).ravel()  # x_k in v -> reference [X_k, U_k]
        self._idu = start[:N] + nn
        self._iz = (start[:N, None] + nn + 1 + np.arange(N_XE)).ravel()
        self._ic = (start[:N, None] + nn + 1 + N_XE + np.arange(n_col)).ravel()
        self._ref_col = n_core + np.arange(N * n_col)
        # rows: the collision rows' places in g_v, and the defects'
        stride_g = nn + N_XE + n_col_g
        gstart = np.arange(N) * stride_g
        self._gcol = (gstart[:, None] + nn + N_XE + np.arange(n_col_g)).ravel()
        self._gdef = (gstart[:, None] + nn + np.arange(N_XE)).ravel()
        self._ggap = (gstart[:, None] + np.arange(nn)).ravel()
        self._du_max = float(du_max)
        self.max_iter = int((options or {}).get("max_iter", 1000))
        opts: dict[str, Any] = {"structure_detection": "auto", "equality": eq, "print_time": False,
                                "error_on_fail": False, "fatrop": {**FATROP_DEFAULTS, **(options or {})}}
        self._solver = ca.nlpsol(name, "fatrop", {"x": self._v, "p": p, "f": ca.cse(f_v), "g": ca.cse(g_v)}, opts)
        self._g_ref = ca.Function(f"{name}_g", [w, p], [g])
        self._stats: dict[str, Any] = {}

    # ------------------------------------------------------------------------------------------- layout
    def to_stagewise(self, wref: np.ndarray) -> np.ndarray:
        """A reference-layout vector (a guess) in the stage-wise layout (``Z_k = X_k+1``, ``dU_k = U_k+1 - U_k``)."""
        N, nn = self.N, N_XE + 1
        v = np.zeros(self.n_v)
        nodes = wref[:(N + 1) * nn].reshape(N + 1, nn)
        v[self._ix] = nodes.ravel()
        v[self._idu] = nodes[1:, N_XE] - nodes[:-1, N_XE]
        v[self._iz] = (nodes[1:, :N_XE] - nodes[:-1, :N_XE]).ravel()
        v[self._ic] = wref[self._ref_col]
        return v

    def to_reference(self, v: np.ndarray) -> np.ndarray:
        out = np.empty(self.n_ref_w)
        out[:self._ix.size] = v[self._ix]
        out[self._ref_col] = v[self._ic]
        return out

    def bounds(self, lbx: np.ndarray, ubx: np.ndarray, lbg: np.ndarray, ubg: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The reference bounds in the stage-wise layout: the rudder-rate rows become the bounds of dU_k."""
        lb = np.full(self.n_v, -np.inf)
        ub = np.full(self.n_v, np.inf)
        n_x = self._ix.size
        lb[self._ix], ub[self._ix] = lbx[:n_x], ubx[:n_x]
        lb[self._ic], ub[self._ic] = lbx[self._ref_col], ubx[self._ref_col]
        n_def = self.N * N_XE
        lb[self._idu], ub[self._idu] = lbg[n_def:n_def + self.N], ubg[n_def:n_def + self.N]
        lg = np.zeros(self.n_g)
        ug = np.zeros(self.n_g)
        off = n_def + self.N
        lg[self._gcol], ug[self._gcol] = lbg[off:], ubg[off:]
        return lb, ub, lg, ug

    # ------------------------------------------------------------------------------------------- solve
    def __call__(self, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, lbg: np.ndarray,
                 ubg: np.ndarray, **_: Any) -> dict[str, Any]:
        """Solve from the reference-layout guess and bounds; the solution in the reference layout (``x``, ``f``,
        ``g`` the reference rows at ``x``; multipliers are not carried over: ``lam_x``, ``lam_g`` zero)."""
        lb, ub, lg, ug = self.bounds(np.asarray(lbx, float), np.asarray(ubx, float), np.asarray(lbg, float),
                                     np.asarray(ubg, float))
        v0 = np.clip(self.to_stagewise(np.asarray(x0, dtype=float)), lb, ub)
        t0 = time.perf_counter()
        sol = self._solver(x0=v0, p=p, lbx=lb, ubx=ub, lbg=lg, ubg=ug)
        self._stats = dict(self._solver.stats())
        self._stats["t_fatrop"] = time.perf_counter() - t0
        w = self.to_reference(np.asarray(sol["x"], dtype=float).ravel())
        g = np.asarray(self._g_ref(w, p), dtype=float).ravel()
        return {"x": w, "f": float(sol["f"]), "g": g, "lam_g": np.zeros(self.n_ref_g),
                "lam_x": np.zeros(self.n_ref_w)}

    def stats(self) -> dict[str, Any]:
        """The last solve's stats, ``return_status`` in IPOPT's words where they mean the same."""
        st = dict(self._stats)
        flag = st.get("return_status", "")
        st["fatrop_status"] = flag
        if st.get("success"):
            st["return_status"] = "Solve_Succeeded"
        elif int(st.get("iter_count", 0)) >= self.max_iter:
            st["return_status"] = "Maximum_Iterations_Exceeded"
        else:
            st["return_status"] = f"fatrop_failed_{flag}"
        return st
