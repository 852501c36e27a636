"""Settings of a fit: :class:`FitOptions` and the bound grammar of ``--bound``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .._settings import Settings
from ..errors import UsageError
from ..params import PARAM_NAMES, QuarterCarParams, load_params
from ..thesis import TABLE_5_1_MS_REL_BOUND, TABLE_5_1_REL_BOUND

__all__ = ["DEFAULT_REL_BOUND", "FIT_CHANNELS", "MS_REL_BOUND", "WIDE_FACTOR", "DOCUMENT_ONLY_KEYS", "FitOptions", "parse_bound", "resolve_bounds"]

#: Channels a fit can use: the model outputs a record can measure.
FIT_CHANNELS = ("a_s", "a_u", "x_s", "x_u", "F_t")
#: Default bound: +-20 % around the initial value (the thesis's rule) ...
DEFAULT_REL_BOUND = TABLE_5_1_REL_BOUND
#: ... except m_s, +-2 %: with accelerations only, it pins the scale.
MS_REL_BOUND = TABLE_5_1_MS_REL_BOUND
#: ``wide=True``: every parameter but m_s within [initial/1000, initial*1000] (log-scaled).
WIDE_FACTOR = 1000.0


#: Keys of a fit document's ``provenance.options`` that are not :class:`FitOptions` fields:
#: the extended fit's structure (``model``, its extensions; ``free``, the fitted extension
#: parameters).  :meth:`FitOptions.from_provenance` sets them aside.
DOCUMENT_ONLY_KEYS = ("model", "free")


@dataclass(frozen=True)
class FitOptions(Settings):
    """Settings of :func:`~qcar_id.fit.fit_records`.

    Every field has a default that reproduces the thesis's fit (time domain,
    accelerations, +-20 % bounds with m_s +-2 %, start at ``thesis-initial``).
    :meth:`to_dict` / :meth:`from_dict` are the one serialisation (fit documents record
    ``to_dict()`` without ``extra`` under ``provenance.options``; batch jobs hash it).
    """

    _what = "fit option"

    domain: str = "time"
    """``"time"`` (discretised model simulated over the record) or ``"frequency"``
    (exact continuous model at the DFT bins)."""
    hold: str = "hermite"
    """Time domain: input hold between samples, ``"hermite"`` (cubic Hermite through
    ``w`` and ``w_dot``; most accurate) or ``"tustin"`` (bilinear, as the thesis's estimator)."""
    channels: tuple[str, ...] = ("a_s", "a_u")
    """Measured channels in the cost, any of the model outputs ``a_s``, ``a_u`` (m/s^2),
    ``x_s``, ``x_u`` (m) and ``F_t`` (N) the record holds; each weighted by its RMS
    (positions: RMS about the mean, as an encoder's zero is arbitrary)."""
    initial: str | QuarterCarParams = "thesis-initial"
    """Start: preset name, parameter file or :class:`QuarterCarParams`."""
    bounds: tuple[tuple[str, str | tuple[float, float]], ...] = ()
    """Bound overrides ``(name, spec)``: ``(lo, hi)`` absolute SI; or the texts of ``--bound``,
    ``"LO:HI"`` absolute SI, ``"PCT%"`` around the initial value, ``"0.1x:10x"`` factors of
    the initial value."""
    fixed: tuple[str, ...] = ()
    """Parameters held at their initial value."""
    wide: bool = False
    """Bounds ``initial/1000 .. initial*1000`` (log-scaled) for every parameter but ``m_s`` (overridden by ``bounds``)."""
    starts: int = 1
    """Number of starts: the initial point plus ``starts - 1`` seeded Latin-hypercube points
    inside the bounds (in log space)."""
    seed: int = 0
    """Seed of the multi-start Latin hypercube."""
    detrend: bool = False
    """Estimate a constant offset on each motion channel, accelerometers (m/s^2) and
    positions (m: an encoder's zero is arbitrary), and report it (time domain; in the
    frequency domain offsets only touch the excluded DC bin)."""
    band: tuple[float, float] | None = None
    """Frequency domain: band of DFT bins used, Hz (default: where the input has power)."""
    use_fd: bool = True
    """Use a recorded ``F_d`` (and ``F_c``) as known inputs (zero when absent)."""
    transient_order: int = 4
    """Frequency domain: degree of the transient (leakage) polynomial over the model's
    denominator, per record and channel."""
    welch_above_s: float | None = 300.0
    """Frequency domain: a record longer than this, s, is fitted on Welch-averaged spectra
    (segments of ``welch_segment_s``, Hann window, half overlap; transients counted as
    leakage; :mod:`qcar_id.fit.welch`) instead of its full DFT, so the problem size depends on
    the band and resolution, not the length; ``0``: always, ``None``: never."""
    welch_segment_s: float = 60.0
    """Frequency domain, Welch-averaged spectra: segment length, s (resolution ``1 / welch_segment_s`` Hz);
    also the longest segment of the time domain's warm start (``time_warm_start``)."""
    welch_weights: str = "white"
    """Frequency domain, Welch-averaged spectra: ``"white"`` (white output noise, the
    full DFT's weights) or ``"noise"`` (each bin by its estimated noise variance)."""
    time_warm_start: bool = True
    """Time domain: start the first start from the frequency-domain fit of the same records
    and its bound multipliers, so a few time-domain iterations (each a pass over the whole
    record) refine it to the time-domain optimum instead of about 16 from ``initial``.  That
    fit is on Welch-averaged spectra at any record length (cheap, no transient variables):
    segments of 8 s, a quarter of the record when shorter, ``welch_segment_s`` when shorter
    still (:data:`qcar_id.fit.core.WARM_SEGMENT_S`).  The convergence test is the same, so the answer is the time-domain optimum: on a bound the same
    barrier point as without it, inside the bounds the same optimum to the test's resolution
    along the poorly determined common scale (``tol``).  When the frequency-domain fit cannot
    be built (too few Welch bins in the band: short dwells) or does not converge, or the
    warm-started solve fails, the fit starts from ``initial``; the fit's notes say which.
    Multi-start: the Latin-hypercube starts stay where they are.  ``False``: start at
    ``initial``."""
    max_iter: int = 200
    """IPOPT iteration limit per start."""
    tol: float = 1e-10
    """IPOPT convergence tolerance (on the objective normalised to mean squared
    scaled residual)."""
    verbose: bool = False
    """Show IPOPT's own output."""
    progress: bool = False
    """Progress bar on stderr for multi-start and joint fits."""
    extra: dict = field(default_factory=dict, compare=False)
    """Free-form provenance (e.g. the command line)."""

    def __post_init__(self) -> None:
        if self.domain not in ("time", "frequency"):
            raise UsageError(f"domain must be 'time' or 'frequency', got {self.domain!r}")
        if self.hold not in ("hermite", "tustin"):
            raise UsageError(f"hold must be 'hermite' or 'tustin', got {self.hold!r}")
        chans = tuple(self.channels)
        bad = [c for c in chans if c not in FIT_CHANNELS]
        if bad or not chans or len(set(chans)) != len(chans):
            raise UsageError(f"channels must be distinct names from {', '.join(FIT_CHANNELS)}, "
                             f"got {','.join(chans)!r}")
        object.__setattr__(self, "channels", chans)
        for name in self.fixed:
            if name not in PARAM_NAMES:
                raise UsageError(f"--fix {name}: unknown parameter; known: {' '.join(PARAM_NAMES)}")
        if not (isinstance(self.starts, int) and self.starts >= 1):
            raise UsageError(f"starts must be an integer >= 1, got {self.starts!r}")
        if self.band is not None:
            lo, hi = self.band
            if not (0 <= lo < hi and math.isfinite(hi)):
                raise UsageError(f"band must be LO:HI Hz with 0 <= LO < HI, got {lo!r}:{hi!r}")
        if self.welch_above_s is not None and not (self.welch_above_s >= 0
                                                   and math.isfinite(self.welch_above_s)):
            raise UsageError(f"welch_above_s must be >= 0 s or None, got {self.welch_above_s!r}")
        if not (self.welch_segment_s > 0 and math.isfinite(self.welch_segment_s)):
            raise UsageError(f"welch_segment_s must be > 0 s, got {self.welch_segment_s!r}")
        if self.welch_weights not in ("white", "noise"):
            raise UsageError(f"welch_weights must be 'white' or 'noise', got {self.welch_weights!r}")
        if not (0 <= self.transient_order <= 8):
            raise UsageError(f"transient_order must be 0..8, got {self.transient_order!r}")

    @classmethod
    def from_dict(cls, data: dict) -> FitOptions:
        """Options from :meth:`to_dict` (``initial`` a preset, a file or the seven values).

        Raises
        ------
        UsageError
            An unknown key (naming the closest field) or a bad value.
        """
        d = dict(data)
        if isinstance(d.get("initial"), dict):
            d["initial"] = QuarterCarParams.from_mapping(d["initial"], source="fit options")
        return super().from_dict(d)

    @classmethod
    def from_provenance(cls, options: dict) -> FitOptions:
        """The options a fit document recorded under ``provenance.options``.

        The extended fit's :data:`DOCUMENT_ONLY_KEYS` are set aside; the ``initial`` that
        extended fits before this version wrote as the text of a parameter object
        (``"QuarterCarParams(...)"``) reads as the default start.  Any other key is
        refused as by :meth:`from_dict`.
        """
        d = {k: v for k, v in (options or {}).items() if k not in DOCUMENT_ONLY_KEYS}
        if isinstance(d.get("initial"), str) and d["initial"].startswith("QuarterCarParams("):
            del d["initial"]
        return cls.from_dict(d)

    def to_document(self) -> dict:
        """:meth:`to_dict` without the free-form ``extra``: a fit document's ``provenance.options``."""
        d = self.to_dict()
        d.pop("extra", None)
        return d

    def initial_params(self) -> QuarterCarParams:
        """The start as parameters.

        Returns
        -------
        QuarterCarParams
            ``initial`` loaded (preset, file or the object itself), SI units.
        """
        return load_params(self.initial)


def parse_bound(spec: str, initial: float, name: str) -> tuple[float, float]:
    """Bounds ``(lo, hi)`` in SI from ``LO:HI``, ``PCT%`` or ``Fx:Gx``.

    Parameters
    ----------
    spec : str or (float, float)
        ``(lo, hi)`` or ``"LO:HI"`` (absolute, SI units of the parameter), ``"PCT%"`` around
        ``initial`` (0 < PCT < 100) or ``"0.1x:10x"`` (factors of ``initial``).
    initial : float
        Initial value of the parameter, SI; must lie inside the bounds.
    name : str
        Parameter name, for messages.

    Returns
    -------
    (float, float)
        Lower and upper bound, SI units of the parameter.

    Raises
    ------
    UsageError
        Malformed spec, ``LO > HI``, a non-positive or infinite bound, or
        ``initial`` outside.
    """
    if not isinstance(spec, str):  # (lo, hi) in SI: the library's form
        try:
            lo, hi = (float(v) for v in spec)
        except (TypeError, ValueError):
            raise UsageError(f"bounds[{name!r}]: give (lo, hi) in SI units, got {spec!r}") from None
        spec = f"{lo!r}:{hi!r}"  # for the messages below
    s = spec.strip()
    try:
        if s.endswith("%"):
            pct = float(s[:-1]) / 100
            if not 0 < pct < 1:
                raise ValueError
            lo, hi = initial * (1 - pct), initial * (1 + pct)
        else:
            a, b = s.split(":")
            if a.endswith("x") and b.endswith("x"):
                lo, hi = initial * float(a[:-1]), initial * float(b[:-1])
            else:
                lo, hi = float(a), float(b)
    except ValueError:
        raise UsageError(
            f"--bound {name}={spec}: use LO:HI (SI units), PCT% (0 < PCT < 100) or FxGx like 0.1x:10x"
        ) from None
    if not (0 < lo <= hi and math.isfinite(hi)):
        raise UsageError(f"--bound {name}={spec}: need 0 < LO <= HI, got {lo:g}:{hi:g}")
    if not lo <= initial <= hi:
        raise UsageError(f"--bound {name}={spec}: the initial value {initial:g} lies outside [{lo:g}, {hi:g}]")
    return lo, hi


def resolve_bounds(options: FitOptions, p0: QuarterCarParams) -> dict[str, tuple[float, float]]:
    """The absolute bounds of every parameter (fixed ones collapse to the initial value).

    Parameters
    ----------
    options : FitOptions
        ``wide``, ``bounds`` and ``fixed`` are used.
    p0 : QuarterCarParams
        Initial values, SI.

    Returns
    -------
    dict of str to (float, float)
        ``{name: (lo, hi)}`` in SI units, every name of
        :data:`~qcar_id.params.PARAM_NAMES`; ``lo == hi`` for a fixed one.
    """
    out: dict[str, tuple[float, float]] = {}
    for name in PARAM_NAMES:
        v = getattr(p0, name)
        if name == "m_s":
            rel = MS_REL_BOUND
            out[name] = (v * (1 - rel), v * (1 + rel))
        elif options.wide:
            out[name] = (v / WIDE_FACTOR, v * WIDE_FACTOR)
        else:
            out[name] = (v * (1 - DEFAULT_REL_BOUND), v * (1 + DEFAULT_REL_BOUND))
    for name, spec in options.bounds:
        if name not in PARAM_NAMES:
            raise UsageError(f"--bound {name}=...: unknown parameter; known: {' '.join(PARAM_NAMES)}")
        out[name] = parse_bound(spec, getattr(p0, name), name)
    for name in options.fixed:
        v = getattr(p0, name)
        out[name] = (v, v)
    return out
