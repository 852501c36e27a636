"""The frequency-domain fit's evaluation over the DFT bins as a small compiled C loop.

The CasADi per-bin function (:func:`~qcar_id.fit.freqdomain._bin_jacobian`) writes the
dense ``J'J`` of every bin (729 numbers with 27 variables) that numpy then sums, 256
bins per call.  Here the same residuals and their exact derivatives are one C loop over
the bins that accumulates cost, ``J'r`` and the upper triangle of ``J'J`` as it goes.  It
has two parts, one translation unit (:func:`translation_unit`), compiled at first use and
cached (:func:`~qcar_id.fit._compile.compiled_c`, keyed by the code that generates it, so
a cached object loads without building the CasADi graph):

* the model, generated: :func:`physics_function` is a CasADi SX function of the one
  definition (:func:`~qcar_id.model.spectra.frf_sx`, from
  :func:`qcar_id.model.equations.matrices`) that gives, at one bin, the fitted channels'
  spectra ``G_c`` and the denominator ``den = Delta / Delta(0)``, with their derivatives
  in the seven log-scaled parameters ``z_p`` (``theta_p = pref_p exp(z_p)``: ``theta_p
  d/dtheta_p``, by CasADi's AD).  :func:`generated_source` writes it with CasADi's code
  generator and makes its numbers lane vectors, so one call gives ``VW`` bins;
* the accumulation, model-independent: ``qcar_id/fit/csrc/fdpass.c`` (package data, with
  ``csrc/vec.h``, the lane vectors it shares with the time-domain pass) calls the
  generated function for ``VW`` bins at a time and forms, per bin and channel::

      r = wgt (H G + level poly / (den L) - Y),   level = 1 / wgt

  with ``dr/dz_p = wgt (H dG - tr dden / den)`` (``tr`` the transient term).  It uses the
  structure a dense ``J'J`` does not see: channel ``c``'s residuals depend on the seven
  parameters and that channel's transient coefficients only, which enter linearly:
  ``dr / dc_m = (j sigma)^m / (den L)`` (and ``j`` times that for the imaginary part), so
  the products of two of their columns summed over the bins are
  ``sum |1 / (den L)|^2 sigma^(m+n)`` times the real or imaginary part of ``j^(m-n)``:
  ``2 nc - 1`` sums instead of ``nc (2 nc + 1)``.

The seven parameters are the lanes of vectors (GCC/clang vector extensions, as wide as the
build's instruction set: 8 doubles with AVX-512, 4 with AVX, 2 otherwise): lanes 0-6 the
parameters, lane 7 a zero pad; a channel's ``J`` row, its ``J'r`` and the parameters' rows
of ``J'J`` are computed on all lanes at once, the transient coefficients' columns ``2m``
and ``2m + 1`` on lane ``m`` of two more vectors.  A lane is a column (no sum is split
across lanes) and every lane of the generated model runs the scalar code's operations, so
every vector width gives the same numbers to the bit.  No ``-ffast-math`` and no
contraction (:data:`~qcar_id.fit._compile._CFLAGS_C`).  The results agree with the CasADi
function and with the hand-written scalar loop with hand-derived derivatives it replaced
(tests/fdpass_scalar.c) to rounding (tests/test_fit_fdpass.py).  Built for this machine
(``-march=native``, the object named by the CPU's identification,
:func:`~qcar_id.fit._compile.compiled_c` with ``native=True``), else with the portable
flags.  What each step is worth: benchmarks/bench_fdpass.py and benchmarks/README.md.
"""

from __future__ import annotations

import ctypes
import hashlib
import re

import numpy as np

from ._compile import c_source, code_version, compiled_c, no_compile

__all__ = ["BLOCK", "bin_pass", "generated_source", "physics_function", "translation_unit"]

#: the loop (qcar_id/fit/csrc/fdpass.c with csrc/vec.h, package data): the translation unit
#: without the sizes' ``#define``s that precede it and the generated model that goes in place
#: of its ``#include "physics.h"`` (:func:`translation_unit`)
_SOURCE = c_source("fdpass.c")

_FUNCS: dict[tuple, object] = {}


def n_coefficients(deg: int, ac: bool) -> int:
    """Complex transient coefficients of a channel: ``deg + 1`` (one more when AC-coupled);
    none for ``deg < 0`` (Welch-averaged spectra, where transients are leakage).  Also the
    CasADi per-bin function's (:mod:`qcar_id.fit.freqdomain` imports it from here)."""
    return 0 if deg < 0 else deg + 1 + (1 if ac else 0)


class BinPass:
    """The compiled loop for one structure (channels, AC flags, degree), ``K`` bins.

    Same interface as :class:`~qcar_id.fit.freqdomain._BinMap`: :meth:`evaluate`
    returns ``(cost, J'r, J'J column-major, residuals)``.
    """

    def __init__(self, cf, lib, ny, nv, K):
        self._cf, self._lib = cf, lib
        self.ny, self.nv, self.K = ny, nv, K
        self.nd = 10 + 6 * ny

    def size1_in(self, i):
        return (self.nv, 7, self.nd)[i]

    def nnz_in(self, i):
        return (self.nv, 7, self.nd * self.K)[i]

    def evaluate(self, V, pref, table):
        """``(cost, J'r, J'J column-major, residuals)`` over all bins (``table``: nd x K, F order)."""
        V = np.ascontiguousarray(V, dtype=np.float64)
        pref = np.ascontiguousarray(pref, dtype=np.float64)
        table = np.asarray(table, dtype=np.float64)
        table = np.ascontiguousarray(table.ravel(order="F") if table.ndim > 1 else table)
        nv = self.nv
        # a wrong size here would be read out of bounds by C
        if V.size != nv or pref.size != 7 or table.size != self.nd * self.K:
            raise ValueError(f"qcar_fd_pass takes {nv} variables, 7 parameters and "
                             f"{self.nd * self.K} table entries; got {V.size}, {pref.size}, "
                             f"{table.size}")
        acc = np.zeros(1 + nv + nv * nv)
        res = np.empty(2 * self.ny * self.K)
        if self._cf(self.K, V.ctypes.data, pref.ctypes.data, table.ctypes.data,
                    acc.ctypes.data, res.ctypes.data) != 0:
            raise RuntimeError("qcar_fd_pass failed")
        H = acc[1 + nv:].reshape(nv, nv)  # upper triangle, row-major
        H = np.triu(H) + np.triu(H, 1).T
        return acc[0], acc[1:1 + nv].copy(), H.ravel(order="F"), res


def _header(channels, ncf, filt=()) -> str:
    """The structure's ``#define``s and tables the source is compiled with."""
    ny = len(channels)
    filt = [int(bool(x)) for x in filt] or [0] * ny
    return (f"#define QY {ny}\n#define NV {7 + 2 * sum(ncf)}\n#define NCMAX {max(ncf + [0])}\n"
            f"#define MM {7 + 2 * max(ncf + [0])}\n"
            f"static const int NCF[{ny}] = {{{', '.join(map(str, ncf))}}};\n"
            f"static const int FILT[{ny}] = {{{', '.join(map(str, filt))}}};\n")


#: numbers of one block of :func:`physics_function`'s output
BLOCK = 18


def physics_function(channels):
    """The model of one bin, from the one definition (:func:`~qcar_id.model.spectra.frf_sx`).

    Inputs: ``theta`` (7, SI units) and the bin's row of the table (its first 10 numbers:
    ``omega`` in rad/s, ``sigma``, the spectra of ``w, w_dot, F_d, F_c`` as re, im).  Output:
    per channel and then for ``den = Delta / Delta(0)`` a block of :data:`BLOCK` numbers:
    ``theta_p d/dtheta_p`` (the derivative in the log-scaled parameter ``z_p``) of the real
    part at 0..6, a zero at 7, of the imaginary part at 8..14, a zero at 15, the value (re,
    im) at 16, 17.

    Returns
    -------
    casadi.Function
        ``qcar_fd_physics``, SX, for :func:`generated_source`.
    """
    import casadi as ca

    from ..model.spectra import frf_sx

    th = ca.SX.sym("theta", 7)
    d = ca.SX.sym("d", 10)
    inputs = {k: (d[2 + 2 * i], d[3 + 2 * i]) for i, k in enumerate(("w", "w_dot", "F_d", "F_c"))}
    out = frf_sx(th, d[0], inputs, tuple(channels))
    blocks = []
    for name in (*channels, "den"):
        z = out[name]
        # the zero in lane 7: the loop reads the derivatives as whole vectors of 8 lanes
        blocks += [ca.horzcat(ca.jacobian(x, th) * th.T, ca.SX(1, 1)) for x in (z.re, z.im)]
        blocks.append(ca.horzcat(z.re, z.im))
    return ca.Function("qcar_fd_physics", [th, d], [ca.densify(ca.vec(ca.horzcat(*blocks)))],
                       {"cse": True})


#: CasADi's generated body, and the forms of its statements rewritten or kept
_BODY = re.compile(r"static int casadi_f0\(const casadi_real\*\* arg, casadi_real\*\* res, "
                   r"casadi_int\* iw, casadi_real\* w, int mem\) \{\n(.*?)\n  return 0;\n\}\n",
                   re.DOTALL)
_ARG = re.compile(r"arg\[(\d+)\]\? (arg\[\1\]\[\d+\]) : 0")
_CONST = re.compile(r"^(  a\d+=)(-?[0-9.]+(?:e[-+]?\d+)?);$", re.MULTILINE)
_X = r"(?:a\d+|[0-9.]+(?:e[-+]?\d+)?)"  # an operand: a local or a number (a vector's
# binary operations take a scalar operand as that number in every lane)
_STATEMENT = re.compile(rf"  (?:vd a\d+(?:, a\d+)*;|a\d+=bc\(-?{_X}\);|a\d+=arg\[[01]\]\[\d+\];|"
                        rf"a\d+=sq\(a\d+\);|a\d+=\({_X}[-+*/]{_X}\);|a\d+=\(-a\d+\);|"
                        r"res\[0\]\[\d+\]=a\d+;)")


def generated_source(channels) -> str:
    """:func:`physics_function` as C on lane vectors: ``qcar_fd_physics(arg, res)``.

    The body is CasADi's code generator's (``casadi.CodeGenerator``: the function's
    statements in its order, each one scalar operation) with its numbers vectors of ``VW``
    doubles (``vd``, csrc/vec.h), so one call evaluates the model at ``VW`` bins, one a
    lane, each lane with the scalar code's operations: the numbers are the scalar
    function's.  CasADi's wrapper is not used; the loop passes every input, so the body's
    ``arg[i] ? arg[i][j] : 0`` becomes ``arg[i][j]`` and ``if (res[0]!=0)`` goes; a constant
    becomes a broadcast ``bc(c)``.  Any statement of another form (an operation the vector
    form does not have) raises ``ValueError``.
    """
    import casadi as ca

    cg = ca.CodeGenerator("qcar_fd_physics.c", {"with_header": False, "verbose": False})
    cg.add(physics_function(channels))
    m = _BODY.search(cg.dump())
    if m is None:
        raise ValueError("CasADi's generated C has no body of the expected form")
    body = _ARG.sub(r"\2", m.group(1).replace("if (res[0]!=0) ", ""))
    body = _CONST.sub(r"\1bc(\2);", body).replace("casadi_sq(", "sq(")
    body = body.replace("casadi_real ", "vd ")
    lines = body.split("\n")
    odd = [x for x in lines if not _STATEMENT.fullmatch(x)]
    if odd:
        raise ValueError(f"CasADi's generated C has a statement the vector form lacks: {odd[0]}")
    return ("/* the model at VW bins, one a lane: generated from the one definition\n"
            "   (qcar_id/fit/_fdpass.py physics_function, casadi.CodeGenerator) */\n"
            "static inline vd sq(vd x) { return x * x; }\n"
            "static inline void qcar_fd_physics(const vd *const *arg, vd *const *res)\n{\n"
            + "\n".join(lines) + "\n}\n")


def translation_unit(channels, ncf, filt=()) -> str:
    """The whole C source of the pass for this structure: the sizes, the loop
    (csrc/fdpass.c with csrc/vec.h) with the generated model (:func:`generated_source`) in
    place of its ``#include "physics.h"``."""
    src = _SOURCE.replace('#include "physics.h"\n', generated_source(channels), 1)
    return _header(channels, ncf, filt) + src


def _key(channels, ncf, filt) -> str:
    """What the object is made from, without building the generated part: the structure,
    the code that generates it, and the loop's text."""
    from ..model import equations, linear, spectra

    loop = hashlib.sha256(_SOURCE.encode()).hexdigest()[:24]
    gen = code_version(physics_function, generated_source, spectra.frf_sx, equations.matrices,
                       linear.state_space)
    return f"{_header(channels, ncf, filt)}|{gen}|{loop}"


def _entry(lib, ny, ncf):
    """``BinPass``'s first arguments for the loop in the shared object ``lib``."""
    cf = lib.qcar_fd_pass
    cf.restype = ctypes.c_int
    cf.argtypes = [ctypes.c_int64] + [ctypes.c_void_p] * 5
    return cf, lib, ny, 7 + 2 * sum(ncf)


def bin_pass(channels, ac_flags, deg, K, filt=()):
    """The compiled loop for this structure and ``K`` bins, or ``None``.

    ``None`` without a working C compiler (or with ``QCAR_ID_NO_COMPILE``): the caller
    then uses the CasADi per-bin function.

    Parameters
    ----------
    channels : sequence of str
        Output channels (``a_s, a_u, x_s, x_u, F_t``).
    ac_flags : sequence of bool
        Per channel, AC-coupled (one more transient coefficient).
    deg : int
        Degree of the transient polynomial (< 0: none, Welch-averaged spectra).
    K : int
        Bins (rows of the table).
    filt : sequence of bool, optional
        Per channel, its transient term goes through its ``H`` too (a channel filtered or
        derived on import: :func:`~qcar_id.fit.freqdomain._bin_function`'s ``filt``).

    Returns
    -------
    BinPass or None
    """
    if no_compile():
        return None
    ncf = [n_coefficients(deg, a) for a in ac_flags]
    filt = tuple(bool(x) for x in filt) if any(filt) and deg >= 0 else ()
    key = (tuple(channels), tuple(ncf), filt)
    if key not in _FUNCS:
        name = ("qcar_fd_pass_" + "_".join(channels) + "_" + "_".join(map(str, ncf))
                + ("_f" + "".join("1" if x else "0" for x in filt) if filt else ""))
        try:
            lib = compiled_c(name, lambda: translation_unit(channels, ncf, filt), native=True,
                             key=_key(channels, ncf, filt))
        except ValueError:  # generated code the vector form does not take: the CasADi function
            lib = None
        _FUNCS[key] = None if lib is None else _entry(lib, len(channels), ncf)
    got = _FUNCS[key]
    return None if got is None else BinPass(*got, K)
