"""Fast numeric evaluation of casadi Functions from Python, shared by every package.

Calling a casadi Function with numpy arrays converts each argument to a DM and back (30-100 us per call);
``Function.buffer()`` evaluates in place on preallocated arrays in a few microseconds. The hot loops (plant step,
estimator, controller, allocation, NLP solver) call their model functions through :class:`BufferedFunction`.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np


def all_finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()`` for the small float arrays of the per-message checks, at a fraction of its cost
    (0.25 against 2 µs for 3 values): the sum of finite values is finite unless it overflows, and only a sum
    that is not finite (a NaN or an Inf in ``a``, or that overflow) takes the element-wise test."""
    return math.isfinite(sum(a.ravel().tolist())) or bool(np.isfinite(a).all())


class BufferedFunction:
    """A casadi Function evaluated on preallocated numpy buffers (``casadi.Function.buffer``).

    Inputs are set from anything numpy can broadcast into the input's dense column; outputs are densified and
    returned as arrays: vectors as 1-D, matrices (n, m) in their natural shape. The returned arrays are the
    buffers themselves (views), overwritten by the next call: copy what must outlive it, or pass ``copy=True``.

    Parameters
    ----------
    fun : casadi.Function
        SX or MX function; it is wrapped once into a densified function of the same inputs.
    copy : bool
        Return copies of the outputs instead of views.
    keep_shape : bool
        Return every output with its casadi shape (n, m), column vectors as (n, 1), instead of 1-D vectors.
    """

    def __init__(self, fun: ca.Function, copy: bool = False, keep_shape: bool = False) -> None:
        ins: list[Any] = fun.sx_in() if fun.is_a("SXFunction") else fun.mx_in()
        outs: list[Any] = fun.call(ins)
        self.fun = ca.Function(fun.name() + "_dense", ins, [ca.densify(o) for o in outs])
        self._copy = copy
        self._buf, self._eval = self.fun.buffer()
        self._in = [np.zeros(self.fun.nnz_in(i)) for i in range(self.fun.n_in())]
        # casadi writes column-major: a (m, n) C-ordered buffer transposed is the (n, m) result
        self._raw = [np.zeros((self.fun.size2_out(i), self.fun.size1_out(i))) for i in range(self.fun.n_out())]
        self._out = [r.T if keep_shape or self.fun.size2_out(i) > 1 else r.reshape(-1) for i, r in enumerate(self._raw)]
        # inputs with more than one column take a column-major ravel of what is passed; vectors take it as it is
        # (a 2-D (n, 1) or (1, n) array for a vector input takes the ravel too, see __call__)
        self._matrix_in = [self.fun.size2_in(i) > 1 for i in range(self.fun.n_in())]
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, r in enumerate(self._raw):
            self._buf.set_res(i, memoryview(r.reshape(-1)))  # type: ignore[call-arg, arg-type]

    def __call__(self, *args: Any) -> list[np.ndarray]:
        for dst, a, matrix in zip(self._in, args, self._matrix_in, strict=True):
            if matrix:
                dst[...] = np.ravel(a, order="F")
            else:
                try:
                    dst[...] = a  # a vector, a scalar: no np.ndim / np.ravel on the hot path
                except ValueError:  # e.g. an (n, 1) column
                    dst[...] = np.ravel(a, order="F")
        self._eval()
        return [o.copy() for o in self._out] if self._copy else self._out

    def first(self, *args: Any) -> np.ndarray:
        """The first output only (a copy: safe to keep)."""
        return self(*args)[0].copy()


class BufferedSolver:
    """A casadi Function with dense inputs and outputs (an ``nlpsol``), called by keyword on preallocated buffers.

    ``solver(x0=..., p=..., lbx=...)`` as for the Function itself, but the arguments are copied into numpy
    buffers and the Function evaluates on them (``casadi.Function.buffer``) instead of converting each argument
    to a DM and each result back: for the NMPC's NLPs (8 inputs, 6 outputs of up to ~1000 values) that
    conversion took 0.5-1 ms per solve. Inputs not given take the Function's defaults (``default_in``), as in
    a keyword call. Returns a dict of new arrays (1-D), scalars (1x1 outputs, such as ``f``) as floats.
    :meth:`stats` gives the statistics of the last call (those of the buffer's own memory, like
    ``Function.stats()`` after a call). An evaluation that fails raises RuntimeError, as the call would. One
    instance has one set of buffers: call it from one thread at a time (the NMPC node's solves run one at a
    time, in line or in its single worker thread).

    Parameters
    ----------
    fun : casadi.Function whose inputs and outputs are all dense column vectors (nlpsol's are).
    """

    def __init__(self, fun: ca.Function) -> None:
        for what, n, sp in (("input", fun.n_in(), fun.sparsity_in), ("output", fun.n_out(), fun.sparsity_out)):
            for i in range(n):
                if not (sp(i).is_dense() and sp(i).size2() == 1):
                    raise ValueError(f"BufferedSolver: {what} {i} of {fun.name()} is not a dense column")
        self.fun = fun
        self._buf, self._eval = fun.buffer()
        self._names_in = fun.name_in()
        self._in = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        self._defaults = [float(fun.default_in(i)) for i in range(fun.n_in())]
        self._out = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
        self._names_out = fun.name_out()
        self._scalar = [fun.size1_out(i) == 1 for i in range(fun.n_out())]  # 1x1: returned as a float
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, r in enumerate(self._out):
            self._buf.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]

    def __call__(self, **kwargs: Any) -> dict[str, Any]:
        unknown = set(kwargs) - set(self._names_in)
        if unknown:
            raise ValueError(f"{self.fun.name()}: no input(s) {sorted(unknown)}; inputs are {self._names_in}")
        for name, dst, default in zip(self._names_in, self._in, self._defaults, strict=True):
            v = kwargs.get(name)
            if v is None:
                dst[...] = default
            else:
                try:
                    dst[...] = v
                except ValueError:  # e.g. an (n, 1) column
                    dst[...] = np.ravel(v, order="F")
        self._eval()
        ret = self._buf.ret()
        if ret != 0:
            raise RuntimeError(f"evaluation of {self.fun.name()} failed (return code {ret})")
        return {name: float(r[0]) if scalar else r.copy()
                for name, r, scalar in zip(self._names_out, self._out, self._scalar, strict=True)}

    def stats(self) -> dict[str, Any]:
        """Statistics of the last call (``return_status``, ``iter_count``, timings, ...)."""
        return self._buf.stats()
