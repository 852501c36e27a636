"""Measured frequency responses against the model (thesis sec. 5.4, Fig. 5-11).

Two estimators, one result type (:class:`FrfResult`):

* :func:`sweep_frf` -- sine dwells.  For each dwell record the complex
  Fourier coefficient at the excitation frequency of ``w`` and of every
  response channel is found by a **least-squares sine fit** over a whole
  number of periods after a settling time.  The fit also carries an offset,
  a linear trend and harmonics 2..K of the excitation.  Why a fit and not an
  exact DFT bin: a DFT bin is exact only when the window holds a whole number
  of periods in a whole number of samples (not so for 7.3 Hz at 1 kHz), and
  it leaks an accelerometer bias drift or the slowly decaying transient of an
  AC-coupled load cell into the fundamental; the fit is exact for any window
  length and keeps offset, trend and harmonics out of the fundamental.  For
  an AC-coupled ``F_t`` the fit also carries the high-pass's own start-up
  transient ``exp(-2 pi f_c t)``.  The
  measured response of output ``y`` is ``Y / W`` (complex coefficients), so
  the amplitude of ``w`` and a small frequency error cancel.
* :func:`random_frf` -- random records.  Welch averaging
  (:func:`scipy.signal.csd`, :func:`scipy.signal.welch`): ``H1 = P_wy / P_ww``
  (unbiased by output noise), ``H2 = P_yy / P_yw`` (unbiased by input noise)
  and the coherence ``|P_wy|^2 / (P_ww P_yy)``.

The model side is the closed-form transfer function
:func:`qcar_id.model.frequency_response` from ``w`` (with ``w' = s w``).  When a
record's ``F_t`` is AC-coupled (dataset attribute ``ac_coupling_hz``,
:attr:`qcar_id.records.Record.ft_ac_coupling_hz`) the model ``F_t`` response is
multiplied by the same first-order high-pass ``s / (s + 2 pi f_c)``, so the
comparison is like for like (0.1 Hz coupling turns the phase by 1.9 degrees
at 3 Hz and 11 degrees at 0.5 Hz).

Conventions: magnitude in SI units of the output per metre of ``w``
((m/s^2)/m, N/m, (m/s)/m); phase of the output relative to ``w`` in degrees
within (-180, 180]; a phasor ``X`` means the signal ``Re(X exp(j 2 pi f t))``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

# each name from its submodule on first use (PEP 562): a Welch-averaged fit needs only
# qcar_id.frf.spectra, and importing this package eagerly cost it 13-16 ms of every process
_WHERE = {
    "plot_frf": "plot", "random_frf": "random", "FRF_OUTPUTS": "response",
    "model_response": "response", "SCHEMA": "result", "DwellFit": "result",
    "FrfPoint": "result", "FrfResult": "result", "frf_report": "result",
    "ChannelFit": "sine", "fit_sine": "sine", "sweep_frf": "sweep",
}

if TYPE_CHECKING:  # what linters and type checkers see
    from .plot import plot_frf
    from .random import random_frf
    from .response import FRF_OUTPUTS, model_response
    from .result import SCHEMA, DwellFit, FrfPoint, FrfResult, frf_report
    from .sine import ChannelFit, fit_sine
    from .sweep import sweep_frf


def __getattr__(name: str):
    if name in _WHERE:
        from importlib import import_module

        value = getattr(import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value  # found once
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *_WHERE})


__all__ = [
    "FRF_OUTPUTS",
    "SCHEMA",
    "ChannelFit",
    "DwellFit",
    "FrfPoint",
    "FrfResult",
    "fit_sine",
    "frf_report",
    "model_response",
    "plot_frf",
    "random_frf",
    "sweep_frf",
]
