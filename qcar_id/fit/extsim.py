"""The extended car (:mod:`qcar_id.extended`) simulated from a record's inputs, for validation.

:func:`simulate_record_extended` does for a model with extensions what
:mod:`qcar_id.fit.validate` does for the linear car, with the very code of the
extended fit: the compiled per-sample outputs and sensitivities of
:mod:`qcar_id.fit.extkernel` (RK4 with ``substeps`` steps per sample, inputs
held as the fit holds them, input delays on the fit's Hermite spline and
Lagrange bracket), pushed through the record's measurement chain (the
import's low-pass and derivative, output delays by the fit's Lagrange
polynomial on the fit's bracket), so a training record scores as the fit
scored it.  Only what the fit estimated besides the parameters is estimated:
the initial state and, when the fit did, a constant offset per motion
channel, by Gauss-Newton on the fit's weighted residuals (channels weighted by
their RMS), from rest.
"""

from __future__ import annotations

import numpy as np

from ..params import PARAM_NAMES, QuarterCarParams
from ..structure import ModelStructure

__all__ = ["simulate_record_extended"]

_MOTION = ("a_s", "a_u", "x_s", "x_u")
#: Gauss-Newton iterations on the initial state (and offsets) at most; it stops when the step
#: is below 1e-9 of the state scale (the sensitivity is nearly constant: two or three).
_GN_ITER = 8


def simulate_record_extended(rec, p: QuarterCarParams, structure: ModelStructure, channels, *,
                             offsets: bool, substeps: int = 4,
                             delay_bracket_s: float | None = None):
    """Outputs of the extended car from ``rec``'s inputs, initial state (and offsets) fitted.

    Parameters
    ----------
    rec : Record
        Needs ``w`` (m) and ``channels``; ``w_dot`` is derived when absent, a recorded
        ``F_d``/``F_c`` (N) is an input.
    p : QuarterCarParams
        The linear part, SI.
    structure : ModelStructure
        Extensions and their values, SI.
    channels : sequence of str
        Channels to simulate (``a_s``, ``a_u``, ``x_s``, ``x_u``, ``F_t``).
    offsets : bool
        Estimate a constant offset per motion channel.
    substeps : int
        RK4 steps per sample (the fit's).
    delay_bracket_s : float, optional
        The fit's delay bracket, s (``solver.delay_bracket_s`` of the fit file): the
        Lagrange delay's nodes reach ``ceil(bracket / dt)`` samples back; default the fit's
        default bracket (``min(10 ms, 24 samples)``).

    Returns
    -------
    u : ndarray, shape (N, 4)
        The inputs (SI).
    y, ym : ndarray, shape (N, ny)
        Measured and simulated channels (SI).
    offsets : dict of str to float
        Estimated offsets by channel (channel unit).
    notes : list of str

    Raises
    ------
    RecordError
        A record without ``w`` or a channel, a chain the model cannot go through
        (:meth:`qcar_id.chain.MeasurementChain.from_record`).
    """
    from ..chain import MeasurementChain
    from .extkernel import record_kernel, state_scale
    from .inputs import prepare_inputs
    from .nonlinear import DELAY_MAX_S, MAX_DELAY_SAMPLES, delay_bracket
    from .options import FitOptions

    chans = tuple(channels)
    # an AC-coupled F_t: the chain puts the model's F_t through the coupling
    u, y, scale, _, notes = prepare_inputs(rec, FitOptions(channels=chans, detrend=offsets))
    dt = 1.0 / rec.sample_rate_hz
    bracket = (min(DELAY_MAX_S, MAX_DELAY_SAMPLES * dt) if delay_bracket_s is None
               else float(delay_bracket_s))
    S = delay_bracket(structure, {f"tau_{c}": bracket for c in structure.delays}, dt)
    chain = MeasurementChain.from_record(rec, chans, delays=tuple(structure.delays), delay_samples=S)
    if "w_dot" in chain.rederived_inputs:  # as the fit: derived again from the measured w
        from ..excitation import derivative

        u = u.copy()
        u[:, 1] = derivative(u[:, 0], fs=rec.sample_rate_hz)
    notes = [*notes, *chain.notes, *chain.warnings]
    ext = structure.param_names()
    names = PARAM_NAMES + tuple(ext)
    cvec = np.array([*p.as_array(), *(structure.values[n] for n in ext)])
    off_ch = tuple(c for c in chans if c in _MOTION) if offsets else ()
    xsc = state_scale(u)
    kern, data, _ = record_kernel(structure, names, 0, len(ext), int(substeps), u, y, scale, xsc, dt,
                                  chain, S, off_ch, param_dirs=False)
    th, dth = cvec, cvec[:len(PARAM_NAMES)]  # the parameters as they are (scaled variables 0)
    V = np.zeros(kern.nv)  # the initial state (units of xsc) and the offsets (of the RMS)
    for _ in range(_GN_ITER):
        _, g, H, _ = kern.evaluate(V, data, th, dth)
        step = np.linalg.lstsq(H, -g, rcond=None)[0]
        V += step
        if np.max(np.abs(step)) < 1e-9:  # the figures then move by far less than 1e-9
            break
    _, _, _, ym = kern.evaluate(V, data, th, dth, keep=True)
    coef = {c: float(scale[chans.index(c)] * V[kern.nS + i]) for i, c in enumerate(off_ch)}
    return u, y, ym, coef, notes
