"""Monte Carlo check of the fit's uncertainty: re-simulate, fit, count coverage.

A clean record of a known car (``truth``) is made once per worker process,
either a random-input record simulated exactly from rest
(:func:`qcar_id.simulate.random_record`) or the response of ``truth`` to the
inputs of a given record file (its ``w``, ``w_dot``, ``F_d``, ``F_c``).  Each
seed adds independent sensor effects to it
(:func:`qcar_id.simulate.apply_sensors`, noise stream
``SeedSequence([noise_seed, seed])``) and fits it on the batch engine.  The
summary gives, per parameter, the spread of the estimates, their bias against
the truth, the mean reported standard error, and the coverage of the reported
95 % intervals (the fraction of seeds whose interval holds the truth; an
honest uncertainty covers about 95 %), with a Wilson 95 % interval on that
fraction.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from . import thesis
from ._result import Result
from ._settings import Settings
from .batch.jobs import JobOutput, JobSpec, canonical_json, process_cache
from .params import PARAM_NAMES, PARAM_UNITS

__all__ = [
    "MonteCarloResult",
    "MonteCarloSettings",
    "ParameterSpread",
    "montecarlo_job",
    "montecarlo_report",
    "montecarlo_specs",
    "montecarlo_summary",
    "noisy_record",
    "plot_montecarlo",
    "wilson_interval",
]

Z95 = 1.959963984540054  # two-sided 95 % standard normal quantile


@dataclass(frozen=True)
class MonteCarloSettings(Settings):
    """What is re-simulated and how.

    With ``record`` unset a random-input record is simulated (thesis sec. 4.4
    shaping, from rest); with ``record`` set, the truth's response to that
    record's inputs is simulated instead (the record should start at rest).
    """

    truth: dict[str, float]
    """The true car: the seven parameters, SI units."""
    seeds: int = 200
    """Number of noisy re-simulations."""
    first_seed: int = 0
    """Seeds are ``first_seed .. first_seed + seeds - 1``."""
    noise_seed: int = 12345
    """Root of the noise streams: seed ``i`` uses ``SeedSequence([noise_seed, i])``."""
    record: str | None = None
    """Record file whose inputs drive the re-simulation (``None``: a random record)."""
    group: str | None = None
    """Group of ``record`` when the file holds several."""
    duration_s: float = 60.0
    """Random record length, s."""
    fs: float = 1000.0
    """Random record sample rate, Hz."""
    w_rms: float = 1e-3
    """RMS of the random road input ``w``, m."""
    band_hz: tuple[float, float] = thesis.ROAD_BAND_HZ
    """Pass band of the road-input shaping filter, Hz."""
    fd_rms: float = 0.0
    """RMS of a random disturbance force ``F_d``, N (0: none)."""
    excitation_seed: int = 0
    """Seed of the random excitation (the same for every Monte Carlo seed)."""
    noise: float = 0.01
    """Sensor white noise, fraction of each noisy channel's RMS."""
    noise_channels: tuple[str, ...] = ("a_s", "a_u")
    """Channels that get the noise."""
    bias_a_s: float = 0.0
    """Accelerometer bias on ``a_s``, m/s^2."""
    bias_a_u: float = 0.0
    """Accelerometer bias on ``a_u``, m/s^2."""
    adc_bits: int | None = None
    """ADC resolution of the accelerometers, bits (``None``: none)."""
    ft_ac_hz: float | None = None
    """AC coupling of ``F_t``: first-order high-pass corner, Hz."""

    def __post_init__(self) -> None:
        from .errors import UsageError
        from .params import load_params

        load_params(dict(self.truth))  # validates the seven values
        if self.seeds < 1:
            raise UsageError(f"--seeds must be >= 1, got {self.seeds}")
        if not (self.noise >= 0 and math.isfinite(self.noise)):
            raise UsageError(f"--noise must be a fraction >= 0, got {self.noise!r}")

    def source(self) -> dict[str, Any]:
        """JSON-ready description of the clean record (the per-process cache key)."""
        if self.record is not None:
            return {"kind": "record", "truth": dict(self.truth)}
        return {"kind": "random", "truth": dict(self.truth), "duration_s": self.duration_s,
                "fs": self.fs, "w_rms": self.w_rms, "band_hz": list(self.band_hz),
                "fd_rms": self.fd_rms, "seed": self.excitation_seed}

    def sensors(self) -> dict[str, Any]:
        """JSON-ready :class:`qcar_id.simulate.SensorSettings` fields."""
        return {"noise": self.noise, "noise_channels": list(self.noise_channels),
                "bias_a_s": self.bias_a_s, "bias_a_u": self.bias_a_u,
                "adc_bits": self.adc_bits, "ft_ac_hz": self.ft_ac_hz}



# --- worker side ------------------------------------------------------------------

def _clean_record(source: dict[str, Any], template=None):
    """The noise-free record of ``truth`` (built once per process by the caller)."""
    import numpy as np

    from .params import load_params
    from .records import Record

    truth = load_params(dict(source["truth"]))
    if source["kind"] == "random":
        from .simulate import RandomSettings, random_record

        return random_record(truth, RandomSettings(
            duration_s=source["duration_s"], fs=source["fs"], w_rms=source["w_rms"],
            band_hz=tuple(source["band_hz"]), fd_rms=source["fd_rms"], seed=source["seed"]))
    from .excitation import derivative
    from .model import simulate

    (w,) = template.require("w", purpose="a Monte Carlo re-simulation")
    fs = template.sample_rate_hz
    w_dot = template.channels["w_dot"] if "w_dot" in template else derivative(w, fs=fs)
    F_d = template.channels.get("F_d")
    F_c = template.channels.get("F_c")
    y = simulate(truth, fs=fs, w=w, w_dot=w_dot, F_d=F_d, F_c=F_c)
    n = w.size
    chans = {"a_s": y["a_s"], "a_u": y["a_u"], "w": np.asarray(w, float),
             "w_dot": np.asarray(w_dot, float), "F_t": y["F_t"],
             "F_d": np.zeros(n) if F_d is None else np.asarray(F_d, float),
             "F_c": np.zeros(n) if F_c is None else np.asarray(F_c, float)}
    return Record(chans, fs, name=template.name, source=template.source,
                  attrs={"params": canonical_json(truth.to_dict())})


def noisy_record(clean, sensors: dict[str, Any], *, noise_seed: int, seed: int):
    """``clean`` with independent sensor effects for ``seed``.

    The noise stream is ``SeedSequence([noise_seed, seed])``, so seeds are
    independent and each one is reproducible on its own.
    """
    import numpy as np

    from .records import Record
    from .simulate import SensorSettings, apply_sensors

    s = SensorSettings(noise=sensors["noise"], noise_channels=tuple(sensors["noise_channels"]),
                       bias_a_s=sensors["bias_a_s"], bias_a_u=sensors["bias_a_u"],
                       adc_bits=sensors["adc_bits"], ft_ac_hz=sensors["ft_ac_hz"])
    rng = np.random.default_rng(np.random.SeedSequence([int(noise_seed), int(seed)]))
    chans, chattrs = apply_sensors(clean.channels, s, fs=clean.sample_rate_hz, rng=rng)
    return Record(chans, clean.sample_rate_hz, name=f"seed_{seed:04d}", source=clean.source,
                  attrs={**clean.attrs, "montecarlo_seed": int(seed)}, channel_attrs=chattrs)


def _covered(row: dict[str, Any], name: str, truth: float) -> bool | None:
    """Whether the 95 % interval of ``name`` in ``row`` holds ``truth``.

    ``None`` when the fit gave no standard error: an interval that is only
    the bound (a parameter the data cannot place) is not a statistical one.
    """
    lo, hi, se = row.get(f"{name}_lo"), row.get(f"{name}_hi"), row.get(f"{name}_se")
    if lo is None or hi is None or se is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    return bool(lo <= truth <= hi)


def montecarlo_job(record, options: dict[str, Any]) -> JobOutput:
    """Batch job ``montecarlo``: one noisy re-simulation, fitted.

    ``options``: ``source`` and ``sensors`` (see :class:`MonteCarloSettings`),
    ``noise_seed``, ``seed`` and ``fit`` (the fit job's options).  The row is
    the fit job's row plus ``seed`` and, per parameter and per scale-free
    ratio ``<p>_m_s``, ``<name>_true`` and ``<name>_covered`` (the 95 %
    interval holds the truth; ``None`` without a standard error).  Ratio
    intervals are ``ratio +- 1.96 se`` from the fit's ratio standard errors.
    """
    from .batch.jobs import fit_job

    source = options["source"]
    clean = process_cache(("montecarlo-clean", canonical_json(source),
                           None if record is None else record.label),
                          lambda: _clean_record(source, record), max_items=4)
    rec = noisy_record(clean, options["sensors"], noise_seed=options["noise_seed"],
                       seed=options["seed"])
    out = fit_job(rec, dict(options["fit"]))
    row = {"seed": int(options["seed"]), **out.row}
    truth = source["truth"]
    for n in PARAM_NAMES:
        row[f"{n}_true"] = truth[n]
        row[f"{n}_covered"] = _covered(out.row, n, truth[n])
    for n in PARAM_NAMES[1:]:
        key = f"{n}_m_s"
        row[f"{key}_true"] = truth[n] / truth["m_s"]
        if out.row.get(key) is not None and out.row.get(f"{key}_se") is not None:
            x, se = out.row[key], out.row[f"{key}_se"]
            row[f"{key}_lo"], row[f"{key}_hi"] = x - Z95 * se, x + Z95 * se
        row[f"{key}_covered"] = _covered(row, key, truth[n] / truth["m_s"])
    return JobOutput(row=row, result=out.result, status=out.status, message=out.message)


# --- client side ----------------------------------------------------------------

def montecarlo_specs(settings: MonteCarloSettings, fit_options: dict[str, Any]) -> list[JobSpec]:
    """One ``montecarlo`` job per seed (a template record is hashed like a batch file)."""
    from ._io import sha256_file

    path = sha = None
    label = "random"
    if settings.record is not None:
        p = Path(settings.record)
        from .errors import UsageError

        if not p.is_file():
            raise UsageError(f"{p}: no such record file")
        from .records import only_group

        only_group(p, settings.group)  # refused now, not in every job: none or several records
        path, sha, label = str(p.resolve()), sha256_file(p), str(p)
    base = {"source": settings.source(), "sensors": settings.sensors(),
            "noise_seed": settings.noise_seed, "fit": dict(fit_options)}
    return [JobSpec(kind="montecarlo", path=path, group=settings.group,
                    options={**base, "seed": s}, sha256=sha, label=f"{label}#seed{s}")
            for s in range(settings.first_seed, settings.first_seed + settings.seeds)]


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k/n`` (95 % by default)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


@dataclass(frozen=True)
class ParameterSpread:
    """Monte Carlo statistics of one parameter over the converged seeds."""

    name: str
    """Parameter name."""
    unit: str
    """SI unit."""
    truth: float
    """True value, SI units."""
    mean: float
    """Mean estimate, SI units."""
    std: float
    """Standard deviation of the estimates (the spread), SI units."""
    bias: float
    """``mean - truth``, SI units."""
    bias_se: float
    """Standard error of the bias, ``std / sqrt(n)``, SI units."""
    mean_se: float
    """Mean of the standard errors the fit reported, SI units."""
    coverage: float
    """Fraction of seeds whose reported 95 % interval holds the truth."""
    coverage_lo: float
    """Lower end of the Wilson 95 % interval on ``coverage``."""
    coverage_hi: float
    """Upper end of the Wilson 95 % interval on ``coverage``."""
    n: int
    """Seeds counted (converged, with an interval)."""
    se_ratio_lo: float = float("nan")
    """Lower end of the 95 % interval on the true ``mean SE / spread`` (chi-square law of the
    spread of ``n`` normal estimates; the mean SE taken as exact)."""
    se_ratio_hi: float = float("nan")
    """Upper end of that interval (200 seeds: about ``0.90-1.10`` times the observed ratio)."""

    @property
    def std_percent(self) -> float:
        """Spread relative to the truth, percent."""
        return 100 * self.std / self.truth

    @property
    def bias_percent(self) -> float:
        """Bias relative to the truth, percent."""
        return 100 * self.bias / self.truth

    @property
    def se_ratio(self) -> float:
        """Mean reported standard error over the observed spread (1: honest)."""
        return self.mean_se / self.std if self.std > 0 else float("nan")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(std_percent=self.std_percent, bias_percent=self.bias_percent,
                 se_ratio=self.se_ratio)
        return d


@dataclass(frozen=True)
class MonteCarloResult(Result):
    """Summary of a Monte Carlo study.

    Attributes
    ----------
    parameters : tuple of ParameterSpread
        One per parameter, in :data:`qcar_id.params.PARAM_NAMES` order, then
        one per scale-free ratio (``"k_s/m_s"``...).
    seeds : int
        Seeds in the study.
    converged : int
        Seeds whose fit succeeded (the statistics use these).
    failed : dict
        Seeds that did not succeed, by status.
    settings : dict
        The :class:`MonteCarloSettings`.
    fit_options : dict
        The fit options of every seed.
    """

    parameters: tuple[ParameterSpread, ...]
    seeds: int
    converged: int
    failed: dict[str, int] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    fit_options: dict[str, Any] = field(default_factory=dict)
    items: Any = field(default=None, repr=False, compare=False)
    """The batch items summarised (per-seed estimates), kept by :func:`montecarlo_summary`
    for :meth:`plot`; not in the document (``None`` when read from one)."""

    def __getitem__(self, name: str) -> ParameterSpread:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def scale_identifiable(self) -> bool:
        """Whether the fit could identify the car's absolute scale.

        With accelerations only (no ``F_t`` in the cost) and no known force
        input, scaling all seven parameters together leaves every acceleration
        unchanged: the ratios are identified, the absolute values only up to
        the bound on ``m_s``, and their coverage says nothing about the intervals.
        """
        chans = self.fit_options.get("channels") or ()
        known_force = (self.settings.get("fd_rms") or 0) > 0 or self.settings.get("record")
        return "F_t" in chans or bool(known_force)

    def report(self) -> str:
        """Plain-text table: :func:`montecarlo_report` of this result."""
        return montecarlo_report(self)

    def plot(self, ax=None, *, items=None, path=None, force: bool = True):
        """Histograms of the relative errors: :func:`plot_montecarlo` of this result.

        Parameters
        ----------
        ax : array of matplotlib Axes, optional
            As :func:`plot_montecarlo`'s; ``None``: a new figure.
        items : list of dict, optional
            The batch items summarised; default: those :func:`montecarlo_summary` kept
            (:attr:`items`).
        path : str or Path, optional
            Also write the figure there, atomically (nothing written without it).
        force : bool
            Replace an existing ``path``.

        Returns
        -------
        matplotlib.figure.Figure

        Raises
        ------
        UsageError
            No items: a result read from a document and no ``items=``.
        """
        from .errors import UsageError

        items = self.items if items is None else items
        if items is None:
            raise UsageError("plot: this Monte Carlo result keeps no per-seed items (read from a "
                             "document): pass them, result.plot(items=batch.items)")
        return plot_montecarlo(self, items, path, ax=ax, force=force)

    def to_pandas(self):
        """One row per parameter: truth, mean, spread, bias, mean SE, coverage."""
        import pandas as pd

        return pd.DataFrame([p.to_dict() for p in self.parameters]).set_index("name")

    def to_csv_frame(self):
        """:meth:`to_pandas` as ``summary.csv`` holds it: the dimensionless columns named
        ``"name [unit]"`` (:func:`qcar_id._io.with_units`: ``coverage [1]``,
        ``std_percent [%]``); ``truth``, ``mean``, ``std``, ``bias``, ``bias_se`` and
        ``mean_se`` are in the row's ``unit`` (the parameter's, ``N/m/kg`` for a ratio).

        Returns
        -------
        pandas.DataFrame
        """
        from ._io import with_units

        df = self.to_pandas()
        units = {c: "1" for c in df.columns if c.startswith(("coverage", "se_ratio"))}
        units.update({c: "%" for c in df.columns if c.endswith("_percent")})
        return with_units(df, units)

    def to_json(self) -> str:
        """The document of :meth:`to_dict` as a strict JSON string."""
        from ._io import dumps

        return dumps(self.to_dict())

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> MonteCarloResult:
        """The inverse of :meth:`to_dict` (a ``qcar-id.montecarlo/1`` document; ``null``
        figures are NaN).

        Raises
        ------
        InputError
            Not a Monte Carlo document.
        """
        from dataclasses import fields

        from .errors import InputError

        if not isinstance(doc, dict) or doc.get("schema") != "qcar-id.montecarlo/1":
            raise InputError("not a Monte Carlo document (schema qcar-id.montecarlo/1)")
        names = {f.name: f.type for f in fields(ParameterSpread)}
        try:
            spreads = tuple(ParameterSpread(**{
                k: (float("nan") if v is None else v) if names[k] == "float" else v
                for k, v in p.items() if k in names}) for p in doc["parameters"].values())
            return cls(parameters=spreads, seeds=int(doc["seeds"]), converged=int(doc["converged"]),
                       failed=dict(doc.get("failed") or {}), settings=dict(doc.get("settings") or {}),
                       fit_options=dict(doc.get("fit_options") or {}))
        except (KeyError, TypeError, AttributeError) as exc:
            raise InputError(f"Monte Carlo document: missing or malformed member {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready document (schema ``qcar-id.montecarlo/1``)."""
        return {"schema": "qcar-id.montecarlo/1", "seeds": self.seeds,
                "converged": self.converged, "failed": dict(self.failed),
                "parameters": {p.name: p.to_dict() for p in self.parameters},
                "coverage": {p.name: p.coverage for p in self.parameters},
                "settings": self.settings, "fit_options": self.fit_options}


def montecarlo_summary(items, settings: MonteCarloSettings | None = None,
                       fit_options: dict[str, Any] | None = None) -> MonteCarloResult:
    """Spread, bias and coverage from the items of a ``montecarlo`` batch.

    Statistics for the seven parameters and the six scale-free ratios
    ``p/m_s`` (the quantities accelerations alone determine).  Only seeds
    with status ``ok`` count; a seed without a standard error for a quantity
    (e.g. ``m_s`` held by its bound) is left out of that quantity's coverage
    (``n`` says how many counted).
    """
    import numpy as np

    ok = [it for it in items if it["status"] == "ok"]
    failed: dict[str, int] = {}
    for it in items:
        if it["status"] != "ok":
            failed[it["status"]] = failed.get(it["status"], 0) + 1
    names = [(n, n, PARAM_UNITS[n]) for n in PARAM_NAMES]
    names += [(f"{n}/m_s", f"{n}_m_s", "1" if n == "m_u" else f"{PARAM_UNITS[n]}/kg")
              for n in PARAM_NAMES[1:]]
    spreads = []
    for label, col, unit in names:
        rows = [it["row"] for it in ok if it["row"].get(col) is not None]
        if not rows and "/" in label:
            continue  # rows without ratios (a job kind that does not report them)
        if rows:
            truth = rows[0][f"{col}_true"]
        elif settings is not None:
            truth = settings.truth[col]
        else:
            truth = float("nan")
        x = np.array([r[col] for r in rows], dtype=float)
        se = np.array([np.nan if r.get(f"{col}_se") is None else r[f"{col}_se"] for r in rows],
                      dtype=float)
        cov = [r[f"{col}_covered"] for r in rows if r.get(f"{col}_covered") is not None]
        k, m = int(sum(cov)), len(cov)
        lo, hi = wilson_interval(k, m)
        std = float(np.std(x, ddof=1)) if x.size > 1 else float("nan")
        # (n-1) s^2 / sigma^2 is chi-square(n-1): the observed ratio over its 95 % range
        r_lo = r_hi = float("nan")
        if x.size > 1 and std > 0 and np.isfinite(se).any():
            from scipy.stats import chi2

            q = np.sqrt(chi2.ppf([0.025, 0.975], x.size - 1) / (x.size - 1))
            r = float(np.nanmean(se)) / std
            r_lo, r_hi = r * float(q[0]), r * float(q[1])
        spreads.append(ParameterSpread(
            name=label, unit=unit, truth=float(truth),
            mean=float(np.mean(x)) if x.size else float("nan"), std=std,
            bias=float(np.mean(x) - truth) if x.size else float("nan"),
            bias_se=std / math.sqrt(x.size) if x.size > 1 else float("nan"),
            mean_se=float(np.nanmean(se)) if np.isfinite(se).any() else float("nan"),
            coverage=k / m if m else float("nan"), coverage_lo=lo, coverage_hi=hi, n=m,
            se_ratio_lo=r_lo, se_ratio_hi=r_hi))
    return MonteCarloResult(parameters=tuple(spreads), seeds=len(items), converged=len(ok),
                            failed=failed,
                            settings=settings.to_dict() if settings is not None else {},
                            fit_options=dict(fit_options or {}), items=list(items))


def montecarlo_report(result: MonteCarloResult) -> str:
    """Plain-text table: spread, bias, mean SE and coverage of the 95 % intervals."""
    lines = [f"Monte Carlo: {result.seeds} seeds, {result.converged} converged"
             + (f" ({', '.join(f'{v} {k}' for k, v in result.failed.items())})"
                if result.failed else ""),
             "",
             f"{'quantity':<9}{'truth':>12}{'mean':>12}{'bias %':>9}{'(SE)':>7}{'spread %':>10}"
             f"{'mean SE %':>10}{'SE/spread':>10}{'(95 %)':>12}{'cover 95%':>11}  {'(Wilson 95 %)':<17}"
             f"{'n':>5}  unit"]
    for p in result.parameters:
        cover = (f"{100 * p.coverage:>10.1f}%  "
                 f"{f'({100 * p.coverage_lo:.1f}-{100 * p.coverage_hi:.1f} %)':<17}"
                 if p.n else f"{'-':>11}  {'(no SE)':<17}")
        lines.append(
            f"{p.name:<9}{p.truth:>12.6g}{p.mean:>12.6g}{p.bias_percent:>9.3f}"
            f"{100 * p.bias_se / p.truth:>7.3f}{p.std_percent:>10.3f}"
            f"{100 * p.mean_se / p.truth:>10.3f}{p.se_ratio:>10.2f}"
            f"{f'({p.se_ratio_lo:.2f}-{p.se_ratio_hi:.2f})':>12}{cover}{p.n:>5}  {p.unit}")
    lines += ["", "bias (SE): mean minus truth and its standard error; coverage: fraction of "
              "seeds whose reported 95 % interval holds the truth (honest: about 95 %); "
              "SE/spread: mean reported standard error over the observed spread (honest: "
              "about 1), with the 95 % interval of the true ratio given the seeds' sampling "
              "(200 seeds resolve it to about +-10 %, and a coverage to about +-3 points); "
              "n: seeds with a standard error"]
    return "\n".join(lines)


def plot_montecarlo(result: MonteCarloResult, items, path: str | Path | None = None, *,
                    ax=None, force: bool = True):
    """Histograms of each parameter's (upper rows) and ratio's (lower rows) relative error.

    Each panel shows ``(estimate - truth) / truth`` in percent over the
    converged seeds, the truth (0), the mean, and the band of +-1.96 mean
    reported standard errors around the mean.

    Parameters
    ----------
    result : MonteCarloResult
        The summary (truth, mean, mean SE, coverage per quantity).
    items : list of dict
        The batch items it summarises (:attr:`qcar_id.batch.BatchResult.items`): the
        per-seed estimates.
    path : str or Path, optional
        Write the figure here, atomically, in the format of its suffix (PNG, PDF,
        SVG; PNG without one).  Without a path nothing is written.
    ax : array of matplotlib Axes, optional
        Draw into these 16 (a 4 x 4 grid: parameters in rows 1-2 with the legend
        in the eighth, ratios in rows 3-4); default: a new figure, closed in
        pyplot once written to ``path``.
    force : bool
        Replace an existing ``path``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import numpy as np
    from matplotlib.ticker import MaxNLocator

    from ._plot import figure_grid, finish_figure

    ok = [it["row"] for it in items if it["status"] == "ok"]
    # 4 x 4: parameters in rows 1-2 (legend in the spare panel), ratios in rows 3-4, so the
    # figure stays readable at page width
    fig, axes, own = figure_grid(ax, 4, 4, what="the Monte Carlo plot draws a 4 x 4 grid",
                                 figsize=(13, 11.5))
    for a in axes.flat:
        a.axis("off")
    for i, p in enumerate(result.parameters):
        a = axes.flat[i] if i < 7 else axes.flat[i + 1]
        a.axis("on")
        col = p.name.replace("/", "_")
        x = np.array([r[col] for r in ok if r.get(col) is not None], dtype=float)
        rel = 100 * (x - p.truth) / p.truth
        a.hist(rel, bins=max(5, min(40, len(rel) // 5 or 5)), color="0.7", edgecolor="0.4")
        a.axvline(0, color="k", lw=1.5, label="truth")
        a.axvline(p.bias_percent, color="C0", lw=1.2, label="mean")
        half = 100 * Z95 * p.mean_se / p.truth
        if math.isfinite(half):
            a.axvspan(p.bias_percent - half, p.bias_percent + half, color="C0", alpha=0.12,
                       label="mean +-1.96 mean SE")
        cover = f"cover {100 * p.coverage:.1f} % (n={p.n})" if p.n else "no SE"
        a.set_title(f"{p.name}: {cover}", fontsize=9)
        a.set_xlabel("estimate - truth, % of truth", fontsize=8)
        a.set_ylabel("runs", fontsize=8)
        # few ticks, small labels: five ticks of -0.010 ... 0.015 ran into each other
        a.xaxis.set_major_locator(MaxNLocator(nbins=4, symmetric=True))
        a.yaxis.set_major_locator(MaxNLocator(nbins=4, integer=True))
        a.tick_params(labelsize=8)
    handles: dict[str, Any] = {}
    for a in axes.flat:
        for h, lab in zip(*a.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    axes.flat[7].legend(list(handles.values()), list(handles), loc="center", fontsize=10)
    title = f"Monte Carlo: {result.seeds} seeds, {result.converged} converged" if own else None
    return finish_figure(fig, path, own=own, force=force, title=title)


def run_montecarlo(
    settings: MonteCarloSettings,
    fit_options: Any,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    force: bool = False,
    progress=None,
    plot: bool = True,
    manifest: dict[str, Any] | None = None,
    progress_label: str | None = None,
):
    """Run a Monte Carlo study on the batch engine and summarise it.

    Writes ``OUT/items/`` and ``OUT/montecarlo.parquet``/``.csv`` (one row
    per seed, by :func:`qcar_id.batch.run_batch`), ``OUT/summary.csv`` and
    ``OUT/summary.json`` (one row per parameter) and, with ``plot``,
    ``OUT/montecarlo.png``.

    Parameters
    ----------
    settings : MonteCarloSettings
    fit_options : FitOptions or dict
        The fit's options, or their :func:`qcar_id.batch.jobs.fit_options_to_dict`.
    out_dir : path
    workers, scheduler, resume, force, progress, manifest, progress_label
        As :func:`qcar_id.batch.run_batch`.
    plot : bool
        Write the histogram figure.

    Returns
    -------
    BatchResult, MonteCarloResult
    """
    from collections.abc import Mapping

    from ._io import atomic_path, write_text_atomic
    from .batch import run_batch

    if not isinstance(fit_options, Mapping):
        from .batch.jobs import fit_options_to_dict

        fit_options = fit_options_to_dict(fit_options)
    specs = montecarlo_specs(settings, fit_options)
    res = run_batch(specs, out_dir, table="montecarlo", workers=workers, scheduler=scheduler,
                    resume=resume, force=force, progress=progress,
                    progress_label=progress_label, manifest={"montecarlo": settings.to_dict(), **(manifest or {})})
    mc = montecarlo_summary(res.items, settings, fit_options)
    out = Path(out_dir)
    write_text_atomic(out / "summary.json", mc.to_json())
    with atomic_path(out / "summary.csv", force=True) as tmp:
        mc.to_csv_frame().to_csv(tmp)
    if plot and mc.converged:
        mc.plot(path=out / "montecarlo.png")
    return res, mc
