"""The time-domain fit's pass over a record as a small compiled C loop.

The CasADi chunk function (:func:`~qcar_id.fit.timedomain._step_function`) runs
every block of samples through a fold whose accumulator carries the model's
matrices and their seven z-derivatives (536 numbers with two channels), read
and written back every block: measured at 1 kHz, 60 s, about 1.8 us per block on
top of 1.6 us per sample.  Here the same recursion is a C loop
(``qcar_id/fit/csrc/tdpass.c``, package data, compiled at first use) over the rows
of the record with the matrices as constant arguments, compiled once per size
(``n`` states, ``ny`` channels, ``m`` propagated sensitivity columns, fixed at
compile time so the loops unroll) with the system compiler, cached like the
CasADi objects (:func:`~qcar_id.fit._compile.compiled_c`).

Per sample it propagates the state ``xi`` and ``S = d xi / d V`` for the seven
parameters and, while they matter, the ``n`` initial-state columns
(``Ad^k diag(scale)``: no forcing); the offsets' columns are constant selectors,
so their parts of ``J'e`` and ``J'J`` are closed-form in three per-channel sums
(``sum w e``, ``sum w J``, ``sum w^2``) instead of dense columns.  ``J'J`` is
summed per channel (no more flops than one sum: the products are the same), so
the covariance's ``J' diag(sigma2_c) J`` comes from the solver's last
evaluation instead of one more pass over the record.  The caller
(:meth:`~qcar_id.fit.timedomain._PassKernel.evaluate`) drives it over chunks
of :data:`CHUNK` samples and drops the initial-state columns once they have
decayed below ``1e-20`` of their start (their further terms are then 20 orders
of magnitude below the sums they would add to), switching to the 7-column loop.
Same sums as the CasADi fold, in another order: the results agree to rounding.
No ``-ffast-math`` (no reassociation, no FMA contraction): the order of every
sum is the one written here.

Each row of ``S`` (and each ``J`` row, ``J'J`` row, the gradient) is held as
a few vectors (GCC/clang vector extensions, as wide as the build's
instruction set: 8 doubles with AVX-512, 4 with AVX, 2 otherwise): the seven
parameters in lanes 0-6, a zero pad in lane 7, the initial-state columns from
lane 8 padded with zeros to a whole vector; ``d(Ad, B0, B1)/dV`` as one
``n x (n + 8)`` array of parameter-lane vectors multiplying ``[x; u; u_next]``;
the next state and the model's outputs as one vector over the states and
channels, ``[0; y_off] + [Ad B0 B1; C D 0] [x; u; u_next]`` column by column.
A lane is a column: no sum is split across lanes, and each column adds the
same terms in the same order as the scalar loop over columns it replaced (a
pad adds only ``+0.0``), so the numbers are those of that loop, and those of
every vector width, to the bit.  Built for this machine (``-march=native``,
the object named by the CPU's identification,
:func:`~qcar_id.fit._compile.compiled_c` with ``native=True``), else with the
portable flags; benchmarks/bench_tdpass.py times both against the scalar loop
(60 s, 1 kHz, AVX-512 Xeon: 8.8 against 32 ms with 11 columns, 6.6 against
23 ms with 7; the portable build about the scalar loop's speed).  The next
sensitivities come first in each sample: they are the chain from sample to
sample, the outputs' Jacobian and the sums are filled in beside it.
"""

from __future__ import annotations

import ctypes
import weakref

import numpy as np

from ._compile import c_source, compiled_c

__all__ = ["CHUNK", "pass_function"]

#: samples per call of the compiled loop (the phase switch is checked between calls)
CHUNK = 4096

#: the C translation unit (qcar_id/fit/csrc/tdpass.c, package data) without the sizes'
#: ``#define``s that precede it
_SOURCE = c_source("tdpass.c")

_FUNCS: dict[tuple, object] = {}


def _wrap(lib):
    """The Python callable of the loop in the shared object ``lib`` (checks its arrays)."""
    cf = lib.qcar_td_pass
    cf.restype = ctypes.c_int
    cf.argtypes = [ctypes.c_int64] + [ctypes.c_void_p] * 15

    # the previous call's arrays (weakly: a record's data is not kept alive) and addresses:
    # a pass over a record calls this once per chunk with the same matrices, and numpy's
    # ``a.ctypes.data`` costs 2 us an array (16 of them, 15 chunks at 60 s, 1 kHz)
    last_refs: list = []
    last_ptrs: list = []

    def fn(nrow, *arrays, _cf=cf, _lib=lib):
        ptrs = []
        for i, a in enumerate(arrays):  # a wrong array here would be read out of bounds by C
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError("qcar_td_pass takes C-contiguous float64 arrays")
            if i < len(last_refs) and last_refs[i]() is a and last_ptrs[i][1] == a.shape:
                ptrs.append(last_ptrs[i][0])  # the same array, not resized since
            else:
                ptrs.append(a.ctypes.data)
                if i < len(last_refs):
                    last_refs[i], last_ptrs[i] = weakref.ref(a), (ptrs[i], a.shape)
                else:
                    last_refs.append(weakref.ref(a))
                    last_ptrs.append((ptrs[i], a.shape))
        if _cf(nrow, *ptrs) != 0:
            raise RuntimeError("qcar_td_pass failed")

    return fn


def acc_size(ny: int, m: int) -> int:
    """Length of the accumulator of the ``m``-column loop."""
    return 1 + m + ny * m * m + ny * m + 2 * ny


def pass_function(n: int, ny: int, m: int):
    """The compiled loop for ``n`` states, ``ny`` channels, ``m`` columns, or ``None``.

    ``None`` without a working C compiler (or with ``QCAR_ID_NO_COMPILE``): the
    caller then uses the CasADi chunk function.

    Returns
    -------
    callable or None
        ``f(nrow, Ad, B0, B1, C, D, dAd, dB0, dB1, dC, dD, yoff, rows, xi, S, acc)``
        on C-contiguous float64 arrays; ``xi``, ``S`` and ``acc`` are updated in place.
    """
    key = (n, ny, m)
    if key in _FUNCS:
        return _FUNCS[key]
    src = f"#define QN {n}\n#define QY {ny}\n#define QM {m}\n" + _SOURCE
    lib = compiled_c(f"qcar_td_pass_n{n}_y{ny}_m{m}", src, native=True)
    fn = None if lib is None else _wrap(lib)
    _FUNCS[key] = fn
    return fn
