"""Calling a CasADi Function on numpy arrays without converting them.

``casadi.Function.__call__`` converts every numpy argument to a ``DM`` and every result back,
element by element: for the iLQR's stage data (a few thousand numbers per call) that costs more
than evaluating the Function. :class:`NumpyCall` binds the arrays' memory to the Function's
buffers instead (``Function.buffer``): an input of CasADi shape (r, c) is read from any
C-contiguous float array of r*c numbers in column-major order, i.e. a numpy (c, r) array such
as a trajectory ``xs`` (T, nx) for a CasADi (nx, T) input; outputs come back as new arrays of
the numpy shape (c, r) (sparse outputs are scattered into dense ones).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["NumpyCall", "SMALL_INPUT"]

#: Inputs of at most this many numbers are copied into a buffer of their own, larger ones bound.
SMALL_INPUT = 4096


class NumpyCall:
    """``f = NumpyCall(fn)``; ``f(*arrays)`` returns a tuple of numpy arrays (see the module
    docstring). Inputs must have exactly ``fn.nnz_in(i)`` numbers (a ValueError names the input
    otherwise); scalars and 1-D arrays are fine."""

    def __init__(self, fn: ca.Function) -> None:
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"NumpyCall: input {fn.name_in(i)} of {fn.name()} is not dense")
        self.fn = fn
        self.n_in, self.n_out = fn.n_in(), fn.n_out()
        self._sizes_in = [fn.nnz_in(i) for i in range(self.n_in)]
        self._buf, self._eval = fn.buffer()
        self._res = [np.zeros(fn.nnz_out(i)) for i in range(self.n_out)]
        self._shape_out = []
        self._scatter = []
        for i in range(self.n_out):
            sp = fn.sparsity_out(i)
            r, c = sp.size1(), sp.size2()
            self._shape_out.append((c, r) if c > 1 else (r,))
            if sp.is_dense():
                self._scatter.append(None)
            else:
                rows, cols = sp.get_triplet()
                self._scatter.append(np.asarray(cols, dtype=np.intp) * r + np.asarray(rows, dtype=np.intp))
            self._buf.set_res(i, memoryview(self._res[i]))
        self._args: list[np.ndarray] = [np.zeros(0)] * self.n_in
        # Small inputs are copied into buffers bound once (a copy of a few hundred numbers costs
        # less than rebinding through SWIG); large ones (the belief factors) are bound, not copied.
        self._own = [n <= SMALL_INPUT for n in self._sizes_in]
        for i, own in enumerate(self._own):
            if own:
                self._args[i] = np.zeros(self._sizes_in[i])
                self._buf.set_arg(i, memoryview(self._args[i]))
        self._copy_out = [sc is None for sc in self._scatter]
        self._size_out = [int(np.prod(shape)) for shape in self._shape_out]

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        if len(args) != self.n_in:
            raise TypeError(f"{self.fn.name()}: expected {self.n_in} arguments, got {len(args)}")
        for i, a in enumerate(args):
            arr = np.asarray(a, dtype=float).reshape(-1)
            if arr.size != self._sizes_in[i]:
                raise ValueError(
                    f"{self.fn.name()}: input {self.fn.name_in(i)}: expected {self._sizes_in[i]} numbers, "
                    f"got {arr.size}"
                )
            if self._own[i]:
                self._args[i][:] = arr
            else:
                arr = np.ascontiguousarray(arr)
                self._args[i] = arr  # kept alive while the buffer points at it
                self._buf.set_arg(i, memoryview(arr))
        self._eval()
        out = []
        for i in range(self.n_out):
            if self._copy_out[i]:
                out.append(self._res[i].reshape(self._shape_out[i]).copy())
            else:
                full = np.zeros(self._size_out[i])
                full[self._scatter[i]] = self._res[i]
                out.append(full.reshape(self._shape_out[i]))
        return tuple(out)
