"""BufferedFunction equals the plain casadi call, for vectors, matrices, SX and MX; BufferedSolver the keyword call."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from msv_model import CyberShip2
from msv_numeric.fastcall import BufferedFunction, BufferedSolver


def test_equals_plain_call_on_the_model() -> None:
    m = CyberShip2()
    rng = np.random.default_rng(11)
    f, jac = BufferedFunction(m.f), BufferedFunction(m.dg_du)
    for _ in range(20):
        x, u, p = rng.normal(size=6), rng.normal(size=5) * 10, rng.normal(size=3)
        np.testing.assert_allclose(f.first(x, u, p), np.asarray(m.f(x, u, p)).ravel(), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(jac.first(x, u), np.asarray(m.dg_du(x, u)), rtol=1e-14, atol=1e-14)


def test_matrix_inputs_outputs_and_mx() -> None:
    A = ca.MX.sym("A", 2, 3)
    b = ca.MX.sym("b", 3)
    fun = ca.Function("f", [A, b], [ca.mtimes(A, b), A.T])
    bf = BufferedFunction(fun, copy=True)
    a = np.arange(6.0).reshape(2, 3)
    y, at = bf(a, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(y, a @ [1.0, 2.0, 3.0])
    np.testing.assert_allclose(at, a.T)
    y2, _ = bf(2 * a, np.zeros(3))
    np.testing.assert_allclose(y, a @ [1.0, 2.0, 3.0])  # copy=True: earlier results are kept
    np.testing.assert_allclose(y2, 0.0)


def test_buffered_solver_equals_the_keyword_call_of_an_nlpsol() -> None:
    """The same solve as ``nlpsol(**kwargs)``: same x, f, g, multipliers and statistics, defaults for the inputs
    not given, new arrays per call; a bad input name or a non-dense function is refused."""
    x = ca.MX.sym("x", 3)
    p = ca.MX.sym("p", 2)
    nlp = {"x": x, "p": p, "f": ca.sumsqr(x - ca.vertcat(p, 1.0)) + x[0] * x[2],
           "g": ca.vertcat(x[0] + x[1], x[1] * x[2])}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
    plain = ca.nlpsol("s", "ipopt", nlp, opts)
    buffered = BufferedSolver(ca.nlpsol("s", "ipopt", nlp, opts))
    args = {"x0": np.array([0.5, 0.1, -0.2]), "p": np.array([2.0, -1.0]), "lbx": np.array([-3.0, -3.0, 0.0]),
            "lbg": np.array([-np.inf, 0.1]), "ubg": np.array([1.0, np.inf])}
    ref = plain(**args)
    out = buffered(**args)
    assert isinstance(out["f"], float) and out["f"] == float(ref["f"])
    for key in ("x", "g", "lam_x", "lam_g"):
        assert np.array_equal(out[key], np.asarray(ref[key]).ravel()), key
    assert buffered.stats()["iter_count"] == plain.stats()["iter_count"] > 0
    assert buffered.stats()["return_status"] == plain.stats()["return_status"] == "Solve_Succeeded"
    again = buffered(**args)
    assert again["x"] is not out["x"] and np.array_equal(again["x"], out["x"])
    # an input not given takes its default (ubx = +inf), as in the keyword call
    assert np.array_equal(buffered(p=args["p"])["x"], np.asarray(plain(p=args["p"])["x"]).ravel())
    with pytest.raises(ValueError, match="no input"):
        buffered(x_init=args["x0"])
    with pytest.raises(ValueError, match="not a dense column"):
        BufferedSolver(ca.Function("m", [x], [ca.reshape(ca.vertcat(x, x), 3, 2)]))


def test_all_finite_is_numpys_test():
    """all_finite agrees with np.isfinite(a).all(), including sums that overflow and arrays of any shape."""
    from msv_numeric.fastcall import all_finite

    rng = np.random.default_rng(3)
    cases = [np.zeros(0), np.array([1e308, 1e308, -1e308]), np.array([[1.0, 2.0], [3.0, np.nan]]),
             np.array([np.inf, -np.inf]), *(rng.normal(size=5) for _ in range(20))]
    for a in cases:
        for bad in (None, np.nan, np.inf, -np.inf):
            b = a.copy()
            if bad is not None and b.size:
                b.flat[rng.integers(b.size)] = bad
            assert all_finite(b) == bool(np.isfinite(b).all()), b
