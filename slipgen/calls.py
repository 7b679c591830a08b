"""Numeric evaluation of CasADi functions on preallocated buffers.

A plain call of a casadi.Function with numpy arguments converts every argument to a DM and
every result back (measured here: ~50 us per argument, ~25 us per result, against ~0.5 us for
the evaluation of a trivial function). Function.buffer() evaluates on caller-owned contiguous
arrays instead; NumericFunction wraps it with numpy in and numpy out.
"""
from __future__ import annotations

import threading

import casadi as ca
import numpy as np


class NumericFunction:
    """f(*args) for a casadi.Function f with dense inputs, through casadi's FunctionBuffer.

    Arguments are anything numpy can flatten to the input's size (column-major for matrices);
    results are new dense arrays: numpy scalars for 1 x 1, 1-D for column vectors, 2-D
    otherwise; a tuple for several outputs, like a casadi call. One buffer per thread, so
    threads may share an instance.
    `function` is the wrapped casadi.Function (for symbolic use).
    """

    def __init__(self, function: ca.Function):
        f = self.function = function
        self.name = f.name()
        self._n_in = [f.nnz_in(i) for i in range(f.n_in())]
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"{self.name}: input {f.name_in(i)} is not dense")
        self._out = []
        for i in range(f.n_out()):
            sp = f.sparsity_out(i)
            rows, cols = sp.get_triplet()
            vector = sp.size2() == 1
            self._out.append((sp.shape, vector, None if sp.is_dense() else
                              (np.asarray(rows, int), np.asarray(cols, int))))
        self._local = threading.local()

    def _buffers(self):
        b = getattr(self._local, "buffers", None)
        if b is None:
            fb, evaluate = self.function.buffer()
            ins = [np.zeros(n) for n in self._n_in]
            outs = [np.zeros(self.function.nnz_out(i)) for i in range(len(self._out))]
            for i, a in enumerate(ins):
                if a.size:
                    fb.set_arg(i, memoryview(a))
            for i, a in enumerate(outs):
                if a.size:
                    fb.set_res(i, memoryview(a))
            b = self._local.buffers = (fb, evaluate, ins, outs)
        return b

    def __call__(self, *args):
        fb, evaluate, ins, outs = self._buffers()
        if len(args) != len(ins):
            raise TypeError(f"{self.name} takes {len(ins)} arguments, got {len(args)}")
        for i, (a, x) in enumerate(zip(ins, args)):
            if type(x) is np.ndarray and x.ndim == 1 and x.size == a.size:
                a[:] = x                  # the common case: a vector of the right size
                continue
            v = np.ravel(np.asarray(x, float), order="F")
            if v.size != a.size:
                raise ValueError(f"{self.name}: argument {i} has {v.size} values, "
                                 f"expected {a.size}")
            a[:] = v
        evaluate()
        if fb.ret() != 0:
            raise RuntimeError(f"evaluation of {self.name} failed (code {fb.ret()})")
        res = []
        for (shape, vector, triplets), nz in zip(self._out, outs):
            if shape == (1, 1):
                res.append(np.float64(nz[0]) if nz.size else np.float64(0.0))
            elif triplets is None:
                res.append(nz.copy() if vector else nz.reshape(shape, order="F").copy())
            else:
                dense = np.zeros(shape)
                dense[triplets] = nz
                res.append(dense.ravel() if vector else dense)
        return res[0] if len(res) == 1 else tuple(res)
