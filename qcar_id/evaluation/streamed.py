"""``evaluate`` on a long record in chunks, with bounded memory (:func:`evaluate_stream`).

The open-loop estimator is a chain of causal filters, so it runs chunk by chunk
from the state the previous chunk left (:meth:`OpenLoopEstimator.process`,
``scipy.signal.lfilter``/``sosfilt`` with ``zi``): the estimates equal the
whole-record ones to round-off.  The scores (Eq. 5.1, 5.2 and the fit percent)
are sums over the samples after the skip, accumulated per chunk; the load
cells' AC coupling of ``F_t`` is a causal high-pass carried across chunks too;
the spline derivative of ``w`` (a record without ``w_dot``) is formed per chunk
with a margin of :data:`SPLINE_MARGIN` samples each side (a cubic spline's
dependence on a sample decays as ``0.268**distance``: at 64 samples it is below
round-off).  Only the lift-off flags (1 byte per sample) are kept whole; the
time series are written to the CSV chunk by chunk, or dropped.

Not streamed (the whole record is read, as before): the tuner, ``compare``,
the Kalman estimator (its levels come from the whole record's spectra) and
its smoother, extended models, dwell records scored in steady state, and a
plot (it draws the whole series).
"""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..estimator.base import SCORED
from ..metrics import skip_samples
from ..params import QuarterCarParams
from ..stream import LazyRecord, RunningStats
from .scoring import DEFAULT_SKIP_S, EstimateResult, default_skip_s

__all__ = ["SPLINE_MARGIN", "STREAM_ABOVE_S", "evaluate_stream"]

#: Records longer than this are evaluated in chunks when the run allows it, s.
STREAM_ABOVE_S = 300.0
#: Samples either side of a chunk for the cubic-spline derivative of ``w``.
SPLINE_MARGIN = 64


class _Score:
    """The sums of Eq. 5.1, 5.2 and the fit percent over the scored samples."""

    def __init__(self) -> None:
        self.err_sq = 0.0
        self.p = RunningStats()
        self.nonzero = False

    def update(self, e: np.ndarray, p: np.ndarray) -> None:
        d = p - e
        self.err_sq += float(np.einsum("i,i->", d, d))
        self.p.update(p)
        self.nonzero = self.nonzero or bool(np.any(p))

    def metrics(self) -> dict[str, float]:
        ratio = self.err_sq / self.p.sum_sq
        return {"db": float(10 * np.log10(ratio)), "percent": float(100 * np.sqrt(ratio)),
                "fit_percent": float(100 * (1 - np.sqrt(self.err_sq) / np.sqrt(self.p.m2)))}


def _references(lrec: LazyRecord, chunk: int):
    """Per chunk ``(start, {name: reference})`` and the notes on how they were formed."""
    from ..excitation import derivative

    names = [k for k in ("w", "w_dot", "F_t", "F_d") if k in lrec]
    spline = "w" in lrec and "w_dot" not in lrec
    fs, n = lrec.sample_rate_hz, lrec.n
    for a, ch in lrec.chunks(names, chunk):
        if spline:
            b = a + ch["w"].size
            lo, hi = max(0, a - SPLINE_MARGIN), min(n, b + SPLINE_MARGIN)
            wide = _span(lrec, "w", lo, hi)
            ch["w_dot"] = derivative(wide, fs=fs)[a - lo:b - lo]
        yield a, ch


def _span(lrec: LazyRecord, name: str, a: int, b: int) -> np.ndarray:
    from ..records import open_record_file
    from ..stream import slice_rows

    with open_record_file(lrec.path) as f:
        g = f if lrec.name in ("/", "") else f[lrec.name]
        return np.asarray(slice_rows(g[name], a, b), dtype=float).reshape(-1) * lrec.factors[name]


def evaluate_stream(lrec: LazyRecord, params: QuarterCarParams, settings=None, *,
                    skip_s: float | None = None, static_load_n: float | None = None,
                    chunk: int | None = None, csv: str | Path | None = None,
                    force: bool = False) -> EstimateResult:
    """Score the open-loop estimator on a record read in chunks (as :func:`~.scoring.evaluate_record`).

    Parameters
    ----------
    lrec : LazyRecord
        Needs ``a_s``, ``a_u`` (m/s^2); ``F_c`` (N) when present.
    params : QuarterCarParams
        The estimator's model of the car (SI).
    settings : EstimatorSettings, optional
        Open-loop settings (defaults when ``None``).
    skip_s : float, optional
        Start-up transient excluded from the scores, s (default as
        :func:`~.scoring.default_skip_s`).
    static_load_n : float, optional
        Static wheel load for the lift-off flags, N (default ``(m_s + m_u) g``).
    chunk : int, optional
        Samples per chunk (default :data:`qcar_id.stream.STREAM_CHUNK`).
    csv : str or Path, optional
        Write the time series here, chunk by chunk (the columns of
        :meth:`EstimateResult.to_pandas`, SI units in the header), atomically.
    force : bool
        Replace an existing ``csv``.

    Returns
    -------
    EstimateResult
        Scores, notes and lift-off flags; no time series (``estimates``,
        ``compared``, ``measured`` are empty; ``samples`` holds the length).

    Raises
    ------
    UsageError
        A record whose scored channels the import low-passed or derived: their zero-phase
        operations need the whole estimate (:func:`~.scoring.evaluate_record` does them).
    """
    from scipy import signal

    from .scoring import estimate_chain

    chained = estimate_chain(lrec)
    if chained:
        raise UsageError(
            f"{lrec.label}: a record read in chunks cannot put the estimates through the "
            "import's zero-phase operations ("
            + "; ".join(f"{k}: {c.describe()}" for k, c in chained.items())
            + "); evaluate it whole")

    from ..estimator.openloop import OpenLoopEstimator
    from ..liftoff import liftoff_from_flags, static_load
    from ..stream import STREAM_CHUNK

    lrec.require("a_s", "a_u", purpose="the estimator")
    chunk = STREAM_CHUNK if chunk is None else int(chunk)
    fs, n = lrec.sample_rate_hz, lrec.n
    auto_skip = skip_s is None
    if skip_s is None:
        skip_s = default_skip_s(lrec.duration_s)
    k0 = skip_samples(skip_s, fs=fs, n=n)
    if static_load_n is not None and not (np.isfinite(static_load_n) and static_load_n > 0):
        raise UsageError(f"static wheel load must be positive and finite, got {static_load_n!r} N")
    load = static_load(params) if static_load_n is None else float(static_load_n)
    est = OpenLoopEstimator(params, fs=fs, settings=settings)
    notes: list[str] = []
    if lrec.frequency_hz:
        f = lrec.frequency_hz
        notes.append(f"dwell at {f:g} Hz: {n} samples hold {f * lrec.duration_s:.4g} "
                     "cycles, not whole cycles, so its periodic steady state cannot be formed: "
                     f"scored from rest after skipping {skip_s:g} s, start-up transient included "
                     "(a dwell of whole cycles is scored in steady state)")
    elif auto_skip and lrec.duration_s < 2 * DEFAULT_SKIP_S:
        notes.append(f"record of {lrec.duration_s:g} s, shorter than {2 * DEFAULT_SKIP_S:g} s: "
                     f"the automatic skip is half of it ({skip_s:g} s), so the {n - k0} "
                     f"samples scored ({(n - k0) / fs:g} s) still hold the estimator's "
                     f"start-up transient (the default skip is {DEFAULT_SKIP_S:g} s); "
                     "the scores are pessimistic: give --skip or a longer record")
    have = [k for k in SCORED if k in lrec or (k == "w_dot" and "w" in lrec)]
    if "w" in lrec and "w_dot" not in lrec:
        notes.append("w' measured: derivative of the cubic spline through w (no w_dot channel)")
    ac = lrec.ft_ac_coupling_hz if "F_t" in lrec else None
    sos = None
    if ac:
        sos = signal.butter(1, ac, btype="highpass", fs=fs, output="sos")
    # which references are zero after the skip (they are written uncompared): known first
    # only when a CSV is written, from a pass over the references
    zero: set[str] = set()
    if csv is not None:
        any_nz = dict.fromkeys(have, False)
        for a, ref in _references(lrec, chunk):
            i0 = max(0, k0 - a)
            for k in have:
                any_nz[k] = any_nz[k] or bool(np.any(ref[k][i0:]))
        zero = {k for k, v in any_nz.items() if not v}
    scores = {k: _Score() for k in have}
    flags = np.empty(n, dtype=bool)
    min_total = np.inf
    zi = np.zeros((1, 2)) if sos is not None else None
    inputs = ["a_s", "a_u"] + (["F_c"] if "F_c" in lrec else [])
    refs = _references(lrec, chunk)
    with ExitStack() as stack:
        writer = None
        if csv is not None:
            from .._io import atomic_path

            tmp = stack.enter_context(atomic_path(Path(csv), force=force))
            fh = stack.enter_context(open(tmp, "w", newline=""))
            writer = _CsvWriter(fh, fs, have, zero, load)
        for a, ch in lrec.chunks(inputs, chunk):
            out = est.process(ch["a_s"], ch["a_u"], ch.get("F_c"))
            a_ref, ref = next(refs)
            assert a_ref == a
            m = ch["a_s"].size
            i0 = max(0, k0 - a)
            comp = {}
            for k in have:
                e = out[k]
                if k == "F_t" and sos is not None:
                    e, zi = signal.sosfilt(sos, e, zi=zi)
                comp[k] = e
                if i0 < m:
                    scores[k].update(e[i0:], ref[k][i0:])
            total = load + out["F_t"]
            flags[a:a + m] = total <= 0.0
            min_total = min(min_total, float(total.min()))
            if writer is not None:
                writer.write(a, out, comp, ref, flags[a:a + m])
    metrics: dict[str, dict[str, float]] = {}
    unscored: dict[str, str] = {}
    for k in SCORED:
        if k not in have:
            unscored[k] = "not measured"
        elif not scores[k].nonzero:
            notes.append(f"{k} not scored: the measured {k} is zero after the skip")
            unscored[k] = "zero after the skip"
        else:
            if k == "F_t" and sos is not None:
                notes.append(f"F_t estimate high-passed at {ac:g} Hz like the AC-coupled load cells")
            metrics[k] = scores[k].metrics()
    missing = [k for k in SCORED if k not in have]
    if missing:
        notes.append(f"not measured, not scored: {', '.join(missing)}")
    notes.append(f"read in chunks of {chunk} samples: the scores accumulated chunk by chunk, "
                 "no time series kept in memory (no plot)")
    lo = liftoff_from_flags(flags, static_load_n=load, fs=float(fs), min_total_n=float(min_total))
    from .scoring import divergence_warnings

    # no time series kept: the scores' and the lift-off's warnings (not the growth check)
    warnings = divergence_warnings({}, {}, metrics, 0, lo,
                                   any("start-up transient" in x for x in notes))
    return EstimateResult(
        record=lrec.label, fs=fs, estimates={}, compared={}, measured={}, metrics=metrics,
        estimator=est.name, settings=est.settings_dict(), description=est.describe(),
        skip_s=float(skip_s), params=params.to_dict(), notes=tuple(notes), liftoff=lo,
        unscored=unscored, samples=n, warnings=tuple(warnings))


class _CsvWriter:
    """The columns of :meth:`EstimateResult.to_pandas`, appended chunk by chunk."""

    def __init__(self, fh, fs: float, have, zero, load: float) -> None:
        self._fh = fh
        self.fs, self.have, self.zero, self.load = fs, have, zero, load
        self._head = True

    def write(self, a, out, comp, ref, flags) -> None:
        import pandas as pd

        from .._io import with_units
        from .scoring import series_units

        m = flags.size
        cols = {"t": (a + np.arange(m)) / self.fs}
        for k in SCORED:
            if k in self.have and k not in self.zero:
                cols[k] = ref[k]
                cols[f"{k}_hat"] = comp[k]
            elif k in out:
                cols[f"{k}_hat"] = out[k]
        cols["F_total_hat"] = self.load + out["F_t"]
        cols["liftoff"] = flags.astype(np.int8)
        df = pd.DataFrame(cols)
        with_units(df, series_units(df.columns)).to_csv(self._fh, index=False, header=self._head,
                                                       float_format="%.9g")
        self._head = False
