"""The nonlinear program (6.25) built once from CasADi expressions, evaluated many times.

An :class:`NLP` holds compiled CasADi functions for the cost c(w), its gradient, the constraints g(w) = 0 and
h(w) <= 0 with their exact Jacobians, and the exact Hessian of the Lagrangian
L = c + λᵀg + σᵀh (the ∇²_ww L block of (6.36a)). All functions take an optional parameter vector p, so a
problem whose data change between solves (the allocation's x̂, τ*, u_prev) is built once and then solved
repeatedly with new p, without rebuilding or re-differentiating anything.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from msv_numeric.fastcall import BufferedFunction

#: a CasADi SX or MX expression (typed as Any: CasADi's stubs cannot express the SX/MX-generic code here)
Symbolic = Any


class Values(NamedTuple):
    """Zeroth-order quantities at one point.

    Attributes
    ----------
    c : float
        Cost c(w) of (6.25a).
    g : numpy.ndarray, shape (n_g,)
        Equality constraints g(w) of (6.25b).
    h : numpy.ndarray, shape (n_h,)
        Inequality constraints h(w) of (6.25c) (feasible where h <= 0).
    """

    c: float
    g: np.ndarray
    h: np.ndarray


class Derivatives(NamedTuple):
    """First-order quantities at one point (dense).

    Attributes
    ----------
    grad_c : numpy.ndarray, shape (n_w,)
        ∇_w c.
    jac_g : numpy.ndarray, shape (n_g, n_w)
        (∇_w g)ᵀ, the Jacobian of g.
    jac_h : numpy.ndarray, shape (n_h, n_w)
        (∇_w h)ᵀ, the Jacobian of h.
    """

    grad_c: np.ndarray
    jac_g: np.ndarray
    jac_h: np.ndarray


def _column(x: Symbolic | None, like: Symbolic) -> Symbolic:
    """Column vector of an optional expression (empty of the symbol's type when None)."""
    if x is None:
        return type(like)(0, 1)
    return ca.vec(x)


@dataclass(frozen=True, eq=False)
class NLP:
    """Nonlinear program min c(w) s.t. g(w) = 0, h(w) <= 0 (6.25), parametrized by p.

    Build it with :meth:`from_casadi` (expressions) or :meth:`from_functions` (CasADi functions).
    The CasADi functions are generated once here; the solver calls them with numbers only.

    Attributes
    ----------
    n_w, n_g, n_h, n_p : int
        Number of decision variables, equality constraints, inequality constraints and parameters.
    w_sym, p_sym : casadi.SX or casadi.MX
        The symbols the problem was built from (used by the IPOPT reference wrapper).
    c_expr, g_expr, h_expr : casadi.SX or casadi.MX
        Cost and constraint expressions (column vectors for g and h).
    name : str
        Name used for the generated CasADi functions.
    hess_pattern, jac_g_pattern, jac_h_pattern : tuple of numpy.ndarray
        (rows, cols) of the structural nonzeros of ∇²_ww L, ∇g and ∇h (for the sparse KKT factorization).
    """

    n_w: int
    n_g: int
    n_h: int
    n_p: int
    w_sym: Any
    p_sym: Any
    c_expr: Any
    g_expr: Any
    h_expr: Any
    name: str
    _values: BufferedFunction
    _derivs: BufferedFunction
    _hess: BufferedFunction
    _grad_lag: BufferedFunction
    hess_pattern: tuple[np.ndarray, np.ndarray]
    jac_g_pattern: tuple[np.ndarray, np.ndarray]
    jac_h_pattern: tuple[np.ndarray, np.ndarray]

    @classmethod
    def from_casadi(
        cls,
        w: Symbolic,
        c: Symbolic,
        g: Symbolic | None = None,
        h: Symbolic | None = None,
        p: Symbolic | None = None,
        name: str = "nlp",
    ) -> NLP:
        """Build the NLP (6.25) from CasADi expressions in the symbols ``w`` (and ``p``).

        Parameters
        ----------
        w : casadi.SX or casadi.MX, shape (n_w, 1)
            Decision-variable symbol (a vector; use ``ca.vertcat`` of several symbols if needed).
        c : casadi expression, scalar
            Cost c(w, p) (6.25a).
        g : casadi expression, optional
            Equality constraints g(w, p) = 0 (6.25b); flattened to a column.
        h : casadi expression, optional
            Inequality constraints h(w, p) <= 0 (6.25c); flattened to a column.
        p : casadi.SX or casadi.MX, optional
            Parameter symbol; values are supplied at solve time.
        name : str
            Prefix of the generated CasADi function names.

        Returns
        -------
        NLP

        Raises
        ------
        ValueError
            If ``w`` is not a purely symbolic vector, ``c`` is not scalar, or an expression depends on a
            symbol other than ``w`` and ``p``.
        """
        if not (isinstance(w, ca.SX | ca.MX) and w.is_valid_input()):
            raise ValueError("w must be a purely symbolic CasADi SX/MX vector")
        if c.numel() != 1:
            raise ValueError(f"the cost c must be scalar, got shape {c.shape}")
        w = ca.vec(w)
        p = type(w)(0, 1) if p is None else ca.vec(p)
        gv, hv = _column(g, w), _column(h, w)
        lam = type(w).sym("lam", gv.numel())
        sig = type(w).sym("sig", hv.numel())
        inputs = [w, p]
        free = [e for e in (c, gv, hv) if _has_free(e, inputs)]
        if free:
            raise ValueError("an expression depends on symbols other than w and p; pass them as p")
        lag = c + ca.dot(lam, gv) + ca.dot(sig, hv)
        hess, grad_lag = ca.hessian(lag, w)
        jac_g, jac_h = ca.jacobian(gv, w), ca.jacobian(hv, w)
        values = ca.Function(f"{name}_values", [w, p], [c, gv, hv])
        derivs = ca.Function(f"{name}_derivs", [w, p], [ca.gradient(c, w), jac_g, jac_h])
        hess_f = ca.Function(f"{name}_hess", [w, p, lam, sig], [hess])  # ∇²_ww L of (6.36a)
        grad_lag_f = ca.Function(f"{name}_grad_lag", [w, p, lam, sig], [grad_lag])  # (6.32a)
        return cls(
            n_w=int(w.numel()),
            n_g=int(gv.numel()),
            n_h=int(hv.numel()),
            n_p=int(p.numel()),
            w_sym=w,
            p_sym=p,
            c_expr=c,
            g_expr=gv,
            h_expr=hv,
            name=name,
            _values=BufferedFunction(values, copy=True, keep_shape=True),
            _derivs=BufferedFunction(derivs, copy=True, keep_shape=True),
            _hess=BufferedFunction(hess_f, copy=True, keep_shape=True),
            _grad_lag=BufferedFunction(grad_lag_f, copy=True, keep_shape=True),
            hess_pattern=_pattern(hess),
            jac_g_pattern=_pattern(jac_g),
            jac_h_pattern=_pattern(jac_h),
        )

    @classmethod
    def from_functions(
        cls,
        n_w: int,
        c: Callable[..., Any],
        g: Callable[..., Any] | None = None,
        h: Callable[..., Any] | None = None,
        n_p: int = 0,
        name: str = "nlp",
    ) -> NLP:
        """Build the NLP from CasADi functions ``c(w[, p])``, ``g(w[, p])``, ``h(w[, p])``.

        The functions are called once on MX symbols (with ``p`` only if ``n_p > 0``) and the result is
        handed to :meth:`from_casadi`.
        """
        w = ca.MX.sym("w", n_w)
        p = ca.MX.sym("p", n_p)
        args = (w, p) if n_p > 0 else (w,)
        return cls.from_casadi(
            w,
            c(*args),
            None if g is None else g(*args),
            None if h is None else h(*args),
            p if n_p > 0 else None,
            name=name,
        )

    # ---------------------------------------------------------------------------------------------- evaluation
    def check_point(self, w: np.ndarray, p: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Validate and convert a point and parameter vector to float arrays of the right shape."""
        w = np.asarray(w, dtype=float).reshape(-1)
        if w.shape != (self.n_w,):
            raise ValueError(f"w must have {self.n_w} entries, got {w.size}")
        p = np.zeros(0) if p is None else np.asarray(p, dtype=float).reshape(-1)
        if p.shape != (self.n_p,):
            raise ValueError(f"p must have {self.n_p} entries, got {p.size}")
        return w, p

    def values(self, w: np.ndarray, p: np.ndarray) -> Values:
        """c(w), g(w), h(w) at ``w`` for parameters ``p`` (arrays as returned by :meth:`check_point`)."""
        c, g, h = self._values(w, p)
        return Values(float(c[0, 0]), g.reshape(-1), h.reshape(-1))

    def derivatives(self, w: np.ndarray, p: np.ndarray) -> Derivatives:
        """∇c, Jacobians of g and h at ``w`` (dense)."""
        gc, jg, jh = self._derivs(w, p)
        return Derivatives(gc.reshape(-1), np.ascontiguousarray(jg), np.ascontiguousarray(jh))

    def hessian_lagrangian(self, w: np.ndarray, p: np.ndarray, lam: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Exact ∇²_ww L(w, λ, σ) with L = c + λᵀg + σᵀh, shape (n_w, n_w), dense and symmetric."""
        return np.ascontiguousarray(self._hess(w, p, lam, sigma)[0])

    def gradient_lagrangian(self, w: np.ndarray, p: np.ndarray, lam: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """∇_w L = ∇c + (∇g) λ + (∇h) σ, the left-hand side of (6.32a), shape (n_w,)."""
        return self._grad_lag(w, p, lam, sigma)[0].reshape(-1)


def _pattern(expr: Symbolic) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the structural nonzeros of a CasADi matrix expression."""
    rows, cols = expr.sparsity().get_triplet()
    return np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def _has_free(expr: Symbolic, inputs: list[Any]) -> bool:
    """Whether ``expr`` depends on symbols that are not among ``inputs``."""
    try:
        ca.Function("free_probe", inputs, [expr])
    except RuntimeError:
        return True
    return False
