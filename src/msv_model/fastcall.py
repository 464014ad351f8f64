"""Fast numeric evaluation of casadi Functions from Python, shared by every package.

Calling a casadi Function with numpy arrays converts each argument to a DM and back (30-100 us per call);
``Function.buffer()`` evaluates in place on preallocated arrays in a few microseconds. The hot loops (plant step,
estimator, controller, allocation, NLP solver) call their model functions through :class:`BufferedFunction`.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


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
