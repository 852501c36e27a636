"""Section 1, the record: channels, RMS, and where the road input puts its power."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..._io import sha256_file
from ...document import Document
from ...params import QuarterCarParams
from ...records import Record
from ._fmt import fmt

__all__ = ["ModeShare", "RecordSection", "compute_record", "render_record"]

_UNITS = {"a_s": "m/s^2", "a_u": "m/s^2", "w": "m", "w_dot": "m/s"}


@dataclass(frozen=True)
class ModeShare:
    """The road input's power near one mode of the reference car."""

    name: str
    """``"sprung"`` or ``"unsprung"``."""
    frequency_hz: float
    """Damped natural frequency of the mode, Hz."""
    zeta: float
    """Damping ratio of the mode."""
    share: float
    """Share of the power of ``w`` within ``f/1.5 .. 1.5 f`` (0-1)."""
    psd_at: float
    """PSD of ``w`` at the mode's frequency, m^2/Hz."""


@dataclass(frozen=True)
class RecordSection:
    """The numbers of section 1."""

    label: str
    """The record's label."""
    samples: int
    """Number of samples."""
    fs: float
    """Sample rate, Hz."""
    duration_s: float
    """Length, s."""
    sha256: str
    """SHA-256 of the record's file."""
    rms: dict[str, float]
    """RMS per channel, SI units."""
    ft_ac_coupling_hz: float | None
    """High-pass corner of an AC-coupled ``F_t``, Hz (None: DC-coupled)."""
    modes: tuple[ModeShare, ...]
    """The two modes with the excitation's power near them."""
    f: np.ndarray = field(repr=False, compare=False)
    """Frequencies of the Welch PSD of ``w``, Hz."""
    psd_w: np.ndarray = field(repr=False, compare=False)
    """Welch PSD of ``w``, m^2/Hz."""

    @property
    def psd_ratio(self) -> float:
        """PSD of ``w`` at the sprung mode over that at the unsprung mode."""
        at = {m.name: m.psd_at for m in self.modes}
        return at["sprung"] / at["unsprung"]

    def to_dict(self) -> dict:
        out = {"samples": self.samples, "fs": self.fs, "rms": self.rms}
        for m in self.modes:
            out[f"w_power_share_{m.name}"] = m.share
            out[f"w_psd_at_{m.name}"] = m.psd_at
        out["w_psd_ratio_sprung_unsprung"] = self.psd_ratio
        return out


def compute_record(rec: Record, p_ref: QuarterCarParams) -> RecordSection:
    """Channels, RMS and the Welch PSD of ``w`` against the modes of ``p_ref``.

    Parameters
    ----------
    rec : Record
        The record (``w`` in m).
    p_ref : QuarterCarParams
        The car whose modes are marked, SI units.

    Returns
    -------
    RecordSection
    """
    from scipy import signal

    from ...model import modes

    fs = rec.sample_rate_hz
    nper = int(min(rec.n, 8 * fs))
    f, Pw = signal.welch(rec["w"], fs=fs, nperseg=nper)
    shares = []
    for m in modes(p_ref):
        band = (f >= m.frequency_hz / 1.5) & (f <= m.frequency_hz * 1.5)
        share = float(np.trapezoid(Pw[band], f[band]) / np.trapezoid(Pw, f))
        shares.append(ModeShare(m.name, m.frequency_hz, m.zeta, share,
                                float(np.interp(m.frequency_hz, f, Pw))))
    return RecordSection(rec.label, rec.n, fs, rec.duration_s, sha256_file(rec.source), rec.rms(),
                         rec.ft_ac_coupling_hz, tuple(shares), f, Pw)


def render_record(doc: Document, sec: RecordSection, figdir: Path) -> list[Path]:
    """Section 1 into ``doc``; the PSD figure into ``figdir``.

    Returns
    -------
    list of Path
        The figure written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    doc.heading("1. The record")
    doc.para(f"`{sec.label}`: {sec.samples} samples at {sec.fs:g} Hz "
             f"({sec.duration_s:g} s), SHA-256 `{sec.sha256}`.")
    rows = []
    for ch, v in sec.rms.items():
        note = ""
        if ch == "F_t" and sec.ft_ac_coupling_hz:
            note = f"AC-coupled, {sec.ft_ac_coupling_hz:g} Hz high-pass"
        rows.append([f"`{ch}`", _UNITS.get(ch, "N"), fmt(v), note])
    doc.table(["channel", "unit", "RMS", "note"], rows, "Channels of the record")
    share_rows = [[m.name, fmt(m.frequency_hz, 3), fmt(m.zeta, 2), f"{100 * m.share:.1f} %",
                   fmt(m.psd_at, 3)] for m in sec.modes]
    doc.table(["mode", "frequency (Hz)", "zeta", "share of w power within f/1.5..1.5 f",
               "PSD of w at f (m^2/Hz)"], share_rows,
              "Where the excitation puts its power (modes of the reference parameter set)")
    doc.para(f"The PSD of `w` is {sec.psd_ratio:.3g} times higher at the sprung mode than at wheel hop: "
             "the excitation is weighted toward the sprung mass, as on the thesis's rig "
             "(\"an order of magnitude lower\" near the unsprung mode).")
    f, Pw = sec.f, sec.psd_w
    fig, ax = plt.subplots(figsize=(7.5, 3.6), constrained_layout=True)
    ax.loglog(f[1:], Pw[1:], color="C0", label="PSD of w (Welch)")
    for m, c in zip(sec.modes, ("C1", "C3"), strict=False):
        ax.axvline(m.frequency_hz, color=c, ls="--", label=f"{m.name} mode {m.frequency_hz:.2f} Hz")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("PSD of w (m$^2$/Hz)")
    ax.set_xlim(0.2, sec.fs / 2)
    ax.set_ylim(Pw[1:].max() * 1e-9, Pw[1:].max() * 5)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Road input spectrum and the two modes")
    path = figdir / "record_w_psd.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    doc.figure(path, "Power spectral density of the road input w, with the modes marked")
    return [path]
