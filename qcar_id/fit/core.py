"""``fit_records``: prepare records, pose the NLP, solve (multi-start), assemble the result."""

from __future__ import annotations

import sys
import time

import numpy as np

from ..errors import RecordError, UsageError
from ..params import PARAM_NAMES, QuarterCarParams
from ..records import Record
from .inputs import prepare_inputs, record_chain
from .options import FitOptions, resolve_bounds
from .solver import get_solver
from .symbolic import MOTION

__all__ = ["excitation_lines", "fit_records"]

_NP = 7


class _JointKernel:
    """The data-free evaluator of a (joint) problem: what a cached solver holds.

    The NLP parameter ``p`` is ``[n_obs, p_ref (7)]``; the data come as a list
    with each record's ``packed`` array (never copied into ``p``); ``x`` is the
    seven log-parameters followed by each record's own variables.
    """

    def __init__(self, kernels):
        self.kernels = kernels
        self.x_offsets = []
        xpos = _NP
        for k in kernels:
            self.x_offsets.append(xpos)
            xpos += k.nv - _NP
        self.nv, self.npar = xpos, 1 + _NP
        self.signature = tuple(k.signature for k in kernels)

    def local(self, V, i):
        k, o = self.kernels[i], self.x_offsets[i]
        return np.concatenate([V[:_NP], V[o:o + k.nv - _NP]])

    def evaluate(self, V, P, data):
        """Cost ``sum r^2``, gradient ``J'r`` and ``J'J`` at ``V`` for ``P`` and the records' ``data``."""
        pref = P[1:1 + _NP]
        res: list = []  # per record, the residuals its kernel kept of this evaluation (or None)
        cost = 0.0
        g = np.zeros(self.nv)
        H = np.zeros((self.nv, self.nv))
        for i, k in enumerate(self.kernels):
            o, m = self.x_offsets[i], k.nv - _NP
            c, gi, Hi = k.evaluate(self.local(V, i), data[i], pref)
            cost += c
            res.append(getattr(k, "last_residuals", None))
            idx = np.r_[0:_NP, o:o + m]
            g[idx] += gi
            H[np.ix_(idx, idx)] += Hi
        self.last_residuals = res
        return cost, g, H


class _Joint:
    """Several records sharing the seven parameters; each has its own extra variables."""

    def __init__(self, parts, pref):
        self.parts = parts
        self.pref = pref
        self.kernel = _JointKernel([p.kernel for p in parts])
        self.offsets = self.kernel.x_offsets
        self.nv = self.kernel.nv
        self.n_obs = sum(p.n_obs for p in parts)
        #: the NLP parameter ``[n_obs, p_ref]``
        self.p = np.concatenate([[float(self.n_obs)], np.asarray(pref, dtype=float)])
        #: each record's data, in its kernel's layout (the records' own arrays: no copy)
        self.data = [p.packed for p in parts]

    def local(self, V, i):
        return self.kernel.local(V, i)

    def evaluate(self, V):
        """Cost, gradient and Gauss-Newton matrix at ``V`` (unnormalised)."""
        return self.kernel.evaluate(V, self.p, self.data)


def _check_band(recs: list[Record], options: FitOptions) -> None:
    """``options.band`` must lie within ``0 .. fs/2`` (Nyquist) of every record."""
    if options.band is None:
        return
    lo, hi = options.band
    for rec in recs:
        nyq = rec.sample_rate_hz / 2
        if hi > nyq:
            raise UsageError(f"{rec.label}: --band {lo:g}:{hi:g} Hz: HI {hi:g} Hz is above the Nyquist "
                             f"frequency {nyq:g} Hz (sample rate {rec.sample_rate_hz:g} Hz); "
                             f"give a band within 0:{nyq:g} Hz")


def excitation_lines(u: np.ndarray, fs: float) -> np.ndarray:
    """Frequencies of the spectral lines of a record's inputs, Hz.

    The inputs ``w``, ``F_d``, ``F_c`` (columns 0, 2, 3 of ``u``), each divided by its RMS,
    make one power spectrum (``|rfft|^2``, DC dropped); a line is a strict local maximum
    within 30 dB of the largest.  A sine dwell holds one (its leakage falls off
    monotonically on both sides), a random or swept record hundreds.

    Parameters
    ----------
    u : ndarray, shape (N, 4)
        Inputs ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N).
    fs : float
        Sample rate, Hz.

    Returns
    -------
    ndarray
        Frequencies of the lines, Hz (ascending).
    """
    P = np.zeros(u.shape[0] // 2 + 1)
    for j in (0, 2, 3):
        r = np.sqrt(np.mean(u[:, j] ** 2))
        if r > 0:
            P += np.abs(np.fft.rfft(u[:, j] / r)) ** 2
    P[0] = 0.0
    if P.size < 3 or not P.max() > 0:
        return np.zeros(0)
    Pp = np.concatenate([[0.0], P, [0.0]])
    # strict on the left, >= on the right: a line midway between two bins counts once
    peak = (Pp[1:-1] > Pp[:-2]) & (Pp[1:-1] >= Pp[2:]) & (P >= 1e-3 * P.max())
    return np.fft.rfftfreq(u.shape[0], 1 / fs)[peak]


def _check_excitation(recs, prepared, options, bounds):
    """A data check of the fit: enough frequencies in the inputs of all records together.

    At each frequency a linear model's channel gives two numbers (gain, phase); fewer
    numbers than free parameters cannot determine them, and IPOPT wanders to its
    iteration limit.  Returns a list holding at most one :class:`~qcar_id.checks.Finding`.
    """
    from ..checks import Finding

    lines, res = [], 0.0
    for rec, pr in zip(recs, prepared, strict=True):
        lines.append(excitation_lines(pr[0], rec.sample_rate_hz))
        res = max(res, rec.sample_rate_hz / rec.n)
    f = np.sort(np.concatenate(lines)) if lines else np.zeros(0)
    # lines of different records closer than the coarsest resolution are one frequency
    n_lines = int(np.sum(np.diff(f) > 1.5 * res)) + 1 if f.size else 0
    ny = len(options.channels)
    n_free = sum(1 for lo, hi in bounds.values() if hi > lo)
    has_force = "F_t" in options.channels or any(np.any(pr[0][:, 2:]) for pr in prepared)
    n_id = n_free - (0 if has_force or n_free < _NP else 1)  # the common scale is free
    if 2 * ny * n_lines >= n_id:
        return []
    where = recs[0].label if len(recs) == 1 else f"{len(recs)} records"
    hz = ", ".join(f"{x:.3g}" for x in f[:4]) + (", ..." if f.size > 4 else "")
    return [Finding("excitation", where, "w", float(n_lines), "1",
                    f"{where}: the inputs excite {n_lines} frequenc{'y' if n_lines == 1 else 'ies'} "
                    f"({hz} Hz; a sine dwell?): each gives {2 * ny} numbers (gain and phase of "
                    f"{', '.join(options.channels)}), fewer than the {n_id} parameters to determine, "
                    "so the fit cannot identify them: a linear 2-DOF model needs excitation at "
                    "more frequencies (fit several dwells together, or a random or swept record)")]


def latin_hypercube(n, d, rng):
    """Latin hypercube of ``n`` points in ``[0, 1]^d``."""
    out = np.empty((n, d))
    for j in range(d):
        out[:, j] = (rng.permutation(n) + rng.random(n)) / n
    return out


def _progress(enabled):
    if not enabled:
        return None, lambda: None

    def show(text):
        sys.stderr.write("\r" + text[:78].ljust(78))
        sys.stderr.flush()

    def done():
        sys.stderr.write("\n")
        sys.stderr.flush()

    return show, done


def _frequency_part(rec, u, y, scale, ac, options, notes):
    """The frequency-domain problem of one record: Welch-averaged spectra when it is longer
    than ``options.welch_above_s``, else its full DFT."""
    if options.welch_above_s is not None and rec.duration_s > options.welch_above_s:
        part = _welch_part(rec, u, y, scale, ac, options, options.welch_segment_s)
        notes.append(f"{rec.label}: {rec.duration_s:g} s is longer than welch_above_s "
                     f"({options.welch_above_s:g} s): fitted on Welch-averaged spectra "
                     f"({part.nseg} Hann segments of {part.nperseg / rec.sample_rate_hz:g} s, "
                     f"half overlap, {part.n_bins} bins of {part.band[0]:g}-"
                     f"{part.band[1]:g} Hz); transients count as leakage, so "
                     "transient_order has no effect")
        return part
    from .freqdomain import FreqDomainRecord

    return FreqDomainRecord(u, y, scale, rec.sample_rate_hz, options.channels, ac, options.band,
                            options.transient_order, rec.label, chain=record_chain(rec, options.channels))


#: The longest Welch segment of the time domain's warm start, s (resolution 0.125 Hz).
WARM_SEGMENT_S = 8.0


def _warm_part(rec, u, y, scale, ac, options):
    """The frequency-domain problem a time-domain fit of ``rec`` starts from: Welch-averaged
    spectra (no transient variables) of segments of ``min(welch_segment_s, WARM_SEGMENT_S,
    duration / 4)``, at any length.

    The warm-started solve takes about 5 iterations whatever the start's resolution (the
    barrier's way down from mu 1e-9), so the cheapest start that is close enough wins: 8 s
    segments hold an eighth of the bins of 60 s ones or of a 60 s record's full DFT
    (measured in-process, loaded machine: the start of a 600 s record 0.93 s against 1.90 s
    on 60 s segments, of a 60 s record 0.13 s against 0.39 s on 15 s ones; the same 5
    time-domain iterations).
    """
    return _welch_part(rec, u, y, scale, ac, options,
                       min(options.welch_segment_s, WARM_SEGMENT_S, rec.duration_s / 4))


def _welch_part(rec, u, y, scale, ac, options, seg_s):
    """The Welch-averaged frequency-domain problem of ``rec`` on segments of ``seg_s`` s."""
    from .welch import WelchFreqDomainRecord

    return WelchFreqDomainRecord(u, y, scale, rec.sample_rate_hz, options.channels, ac,
                                 options.band, round(seg_s * rec.sample_rate_hz), rec.label,
                                 options.welch_weights, chain=record_chain(rec, options.channels))


def _warm_start(recs, options, pref, lb, ub, notes):
    """The seven log-parameters of the frequency-domain fit of ``recs`` and their bound
    multipliers, or ``None``.

    A time-domain fit (:attr:`FitOptions.time_warm_start`) starts from there: every
    time-domain iteration is a pass over the whole record, a frequency-domain one
    (Welch-averaged spectra) costs next to nothing, and the two optima lie close, so
    IPOPT needs a few time-domain iterations instead of about 16.  The answer is still the
    time-domain optimum (same NLP, same convergence test); only the start moved.  Each
    record's frequency-domain problem is dropped before the time-domain one is built
    (bounded memory: never both at once).
    """
    t = time.perf_counter()
    parts = []
    try:
        for rec in recs:
            u, y, scale, ac, _ = prepare_inputs(rec, options)
            parts.append(_warm_part(rec, u, y, scale, ac, options))
            del u, y
    except (UsageError, RecordError) as exc:  # e.g. a band of too few Welch bins
        notes.append(f"time domain: no frequency-domain start ({exc}); started from the initial "
                     "values instead")
        return None
    prob = _Joint(parts, pref)
    flb = np.full(prob.nv, -np.inf)
    fub = np.full(prob.nv, np.inf)
    flb[:_NP], fub[:_NP] = lb[:_NP], ub[:_NP]
    handle = get_solver(prob.kernel, tol=options.tol, max_iter=options.max_iter, verbose=False)
    x, _, st, _ = handle.solve(np.zeros(prob.nv), flb, fub, prob.p, prob.data)
    segs = sorted({round(p.nperseg / r.sample_rate_hz, 6) for p, r in zip(parts, recs, strict=True)})
    del prob, parts
    wall = time.perf_counter() - t
    if not st.get("success") or not np.all(np.isfinite(x[:_NP])):
        notes.append(f"time domain: the frequency-domain fit meant as its start did not converge "
                     f"({st.get('return_status')}); started from the initial values instead")
        return None
    notes.append(f"time domain: warm-started from the frequency-domain fit (Welch-averaged "
                 f"spectra, {'/'.join(f'{s:g}' for s in segs)} s segments; "
                 f"{st.get('iter_count')} iterations, {wall:.2f} s); the answer is the time-domain "
                 "optimum (same convergence test), only its start moved")
    return np.clip(x[:_NP], lb[:_NP], ub[:_NP]), handle.lam_x[:_NP].copy()


def fit_records(records: list[Record] | Record, options: FitOptions = FitOptions()):
    """Fit the seven parameters to one or several records (jointly).

    Parameters
    ----------
    records : Record or list of Record
        Each needs ``w`` (m), the chosen channels, and ideally ``w_dot`` (m/s;
        derived by :func:`qcar_id.excitation.derivative` when absent).  A
        recorded ``F_d``/``F_c`` (N) is used as a known input.
    options : FitOptions
        Domain, channels, start, bounds (SI), band (Hz), solver settings.

    Returns
    -------
    FitResult
        Parameters in SI units with uncertainties and quality figures.  Check
        ``result.success``: a failed IPOPT solve is returned, not raised.

    Raises
    ------
    UsageError
        No record, all seven parameters fixed, a band above a record's Nyquist
        frequency or holding fewer than 20 DFT bins, bad bounds.
    RecordError
        A record that cannot be fitted (see :func:`prepare_inputs`).
    """
    from .result import build_result

    t_start = time.perf_counter()
    recs = [records] if isinstance(records, Record) else list(records)
    if not recs:
        raise UsageError("fit needs at least one record")
    p0 = options.initial_params()
    bounds = resolve_bounds(options, p0)
    if all(lo >= hi for lo, hi in bounds.values()):
        raise UsageError("all seven parameters are fixed (--fix, or --bound with LO = HI): "
                         "nothing to fit; leave at least one free")
    from ..checks import check_records

    # data checks first: a sample interval written as the rate stops here (exit 3)
    findings = check_records(recs, p0, options.channels, detrend=options.detrend)
    _check_band(recs, options)
    pref = p0.as_array()
    notes: list[str] = []
    chain_warnings: list[str] = []
    chains: list[dict] = []
    parts = []
    prepared = []
    z_warm = None
    if options.domain == "time" and options.time_warm_start:
        lb7 = np.log(np.array([bounds[nm][0] for nm in PARAM_NAMES]) / pref)
        ub7 = np.log(np.array([bounds[nm][1] for nm in PARAM_NAMES]) / pref)
        z_warm = _warm_start(recs, options, pref, lb7, ub7, notes)
    t_build = time.perf_counter()
    for rec in recs:
        u, y, scale, ac, nts = prepare_inputs(rec, options)
        notes += nts
        chain = record_chain(rec, options.channels)
        notes += chain.notes
        chain_warnings += chain.warnings
        if not chain.is_identity:
            chains.append(chain.to_dict())
        if options.domain == "time":
            from .timedomain import TimeDomainRecord

            offs = tuple(c for c in options.channels if c in MOTION) if options.detrend else ()
            # channels filtered or derived on import: the model output goes through the same
            parts.append(TimeDomainRecord(u, y, scale, np.ones(rec.n, bool), rec.sample_rate_hz,
                                          options.hold, options.channels, ac, offs, chain))
            if options.band is not None and not any("--band" in n for n in notes):
                notes.append("time domain: --band has no effect (it selects the DFT bins of the "
                             "frequency-domain fit)")
        else:
            parts.append(_frequency_part(rec, u, y, scale, ac, options, notes))
            if options.detrend:
                notes.append("frequency domain: --detrend has no effect (offsets only touch the "
                             "DC bin, which is not fitted)")
        # the part's own arrays where it has them (the time domain keeps views of its packed
        # samples): one copy of the record's samples instead of two
        prepared.append((getattr(parts[-1], "u", u), getattr(parts[-1], "y", y), scale, ac))
    del u, y
    findings = list(findings) + _check_excitation(recs, prepared, options, bounds)
    prob = _Joint(parts, pref)
    build_s = time.perf_counter() - t_build
    # bounds in z = log(p / p_ref); extra variables are free
    lb = np.full(prob.nv, -np.inf)
    ub = np.full(prob.nv, np.inf)
    for i, name in enumerate(PARAM_NAMES):
        lo, hi = bounds[name]
        lb[i], ub[i] = np.log(lo / pref[i]), np.log(hi / pref[i])
    # one solver per problem structure; the data reach its evaluator with each solve
    def cold():  # built when a start needs it: a warm-started single start does not (~10 ms)
        return get_solver(prob.kernel, tol=options.tol, max_iter=options.max_iter,
                          verbose=options.verbose)

    warm_handle = None
    if z_warm is not None:
        warm_handle = get_solver(prob.kernel, tol=options.tol, max_iter=options.max_iter,
                                 verbose=options.verbose, warm=True)
    # a progress line redrawn with \r belongs on a terminal, not in a log file
    want = options.progress and (options.starts > 1 or len(recs) > 1)
    show, done = _progress(want and sys.stderr.isatty())
    # in a log file: one line per finished start instead
    log_starts = want and options.starts > 1 and not sys.stderr.isatty()
    starts = [np.zeros(_NP) if z_warm is None else z_warm[0]]
    if options.starts > 1:  # numpy.random is imported on first use: only a multi-start needs it
        U = latin_hypercube(options.starts - 1, _NP, np.random.default_rng(options.seed))
        for row in U:
            starts.append(lb[:_NP] + row * (ub[:_NP] - lb[:_NP]))
    runs = []
    for si, z0 in enumerate(starts):
        x0 = np.zeros(prob.nv)
        x0[:_NP] = z0
        cb = None
        if show:
            def cb(k, f, si=si):
                show(f"fit: start {si + 1}/{len(starts)}, evaluation {k}, cost {f:.3e}")
        if si == 0 and warm_handle is not None:  # the frequency-domain fit's point and multipliers
            lam0 = np.zeros(prob.nv)
            lam0[:_NP] = z_warm[1]
            h = warm_handle
            x, f, st, wall = h.solve(x0, lb, ub, prob.p, prob.data, on_eval=cb, lam_x0=lam0)
            if not st.get("success"):  # the initial values then, as without the warm start
                notes.append(f"time domain: the warm-started solve ended {st.get('return_status')}; "
                             "solved again from the initial values")
                x0[:_NP] = z0 = np.zeros(_NP)
                h = cold()
                x, f, st, wall = h.solve(x0, lb, ub, prob.p, prob.data, on_eval=cb)
        else:
            h = cold()
            x, f, st, wall = h.solve(x0, lb, ub, prob.p, prob.data, on_eval=cb)
        if st.get("return_status") == "Invalid_Number_Detected":
            # a wide Latin-hypercube start can place the modes far beyond fs/2: the record's
            # simulation overflows and IPOPT stops; the other starts still count
            notes.append(f"start {si + 1} of {len(starts)}: the model's response overflows at "
                         "its start point (cost not finite), so it was not solved")
        runs.append({"x": x, "f": f, "stats": st, "wall_s": wall, "n_evals": h.n_evals,
                     "eval_s": h.t_eval, "start": z0, "evaluated": h.evaluated_at(x),
                     "residuals": h.residuals_at(x)})
        if log_starts:
            # a start IPOPT could not evaluate has no cost (it reads 0): "failed", not "cost 0"
            sys.stderr.write(
                f"fit: start {si + 1}/{len(starts)} failed: {st.get('return_status')} (the "
                f"model overflows at its start point; not solved), {wall:.1f} s\n"
                if st.get("return_status") == "Invalid_Number_Detected" else
                f"fit: start {si + 1}/{len(starts)} done: {st.get('return_status')}, "
                f"cost {f:.3e}, {wall:.1f} s\n")
            sys.stderr.flush()
    done()
    ok = [r for r in runs if r["stats"].get("success")]
    best = min(ok or runs, key=lambda r: r["f"])
    # how many starts reached the best minimum: same cost and same ratios p/m_s (log space;
    # with accelerations alone the common scale is flat, so the ratios are what is determined)
    def _ratios(v):
        return v[1:_NP] - v[0]

    reached = sum(1 for r in ok if abs(r["f"] - best["f"]) <= 1e-6 * max(best["f"], 1e-300) + 1e-14
                  and np.max(np.abs(_ratios(r["x"]) - _ratios(best["x"]))) < 1e-3)
    return build_result(recs, options, prob, p0, bounds, best, runs, reached, notes,
                        build_s=build_s, total_s=time.perf_counter() - t_start, prepared=prepared,
                        checks=findings, extra_warnings=chain_warnings, chains=chains)


def params_from_z(z, pref) -> QuarterCarParams:
    """Parameters ``p_ref * exp(z)`` from the log-scaled variables.

    Parameters
    ----------
    z : array_like
        Log-scaled variables (dimensionless); the first seven are used.
    pref : array_like, shape (7,)
        Reference parameters, SI (:data:`~qcar_id.params.PARAM_NAMES` order).

    Returns
    -------
    QuarterCarParams
        SI units.
    """
    return QuarterCarParams.from_array(np.asarray(pref) * np.exp(np.asarray(z)[:_NP]))
