"""The fitted model out of qcar-id: MATLAB, python-control, JSON and C for a rig's computer.

``qcar-id export FIT.json --to mat|control|json|c`` (docs/cli/export.md):

* :func:`model_matrices` -- the two-port quarter car of :func:`qcar_id.model.state_space`
  (state ``x_s v_s x_u v_u``, inputs ``w w_dot F_d F_c``, the nine outputs of
  :data:`qcar_id.model.OUTPUTS`), continuous and, given a sample rate,
  discretised with a zero-order hold (MATLAB's ``c2d`` default), names and
  SI units of every signal.
* :func:`to_control` -- the same as a python-control ``StateSpace`` with named
  signals (:func:`qcar_id.model.to_control` of a fit file; python-control is a
  test dependency, imported when called).
* :func:`streaming_estimator` -- the open-loop or Kalman estimator whose
  streaming ``step`` the live loop runs and the C source reproduces.
* :func:`c_source` -- a C99 header and source of that estimator's discrete
  step: fixed matrices, no allocation, double precision, one state struct.
* :func:`export_fit` -- the command's library call: one of the four files.

A fit with nonlinear extensions (friction, cubic springs, ...) is exported as
its linear part (the seven parameters), and every export says so in a note.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import UsageError
from .model import INPUTS, OUTPUTS, STATES, UNITS, state_space
from .params import QuarterCarParams

__all__ = [
    "EXPORT_FORMATS",
    "ESTIMATOR_OUTPUTS",
    "ExportResult",
    "c_source",
    "export_fit",
    "fit_sample_rate",
    "linear_model",
    "model_matrices",
    "streaming_estimator",
    "to_control",
]

#: What ``--to`` writes.
EXPORT_FORMATS: tuple[str, ...] = ("mat", "control", "json", "c")
#: Outputs of an estimator's step, in order, SI units.
ESTIMATOR_OUTPUTS: tuple[tuple[str, str], ...] = (("w", "m"), ("w_dot", "m/s"), ("F_t", "N"),
                                                   ("F_d", "N"))
#: Units of the two-port model's states.
STATE_UNITS: dict[str, str] = {"x_s": "m", "v_s": "m/s", "x_u": "m", "v_u": "m/s"}
#: The discretisation of the exported discrete model.
DISCRETE_METHOD = "zoh"


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_fit` wrote.

    Attributes
    ----------
    paths : tuple of Path
        The files written (two for ``c``: header and source).
    fmt : str
        One of :data:`EXPORT_FORMATS`.
    fs : float or None
        Sample rate of the discrete model or step, Hz (``None``: continuous only).
    notes : tuple of str
        One line each: the linear part of a nonlinear fit, no sample rate, ...
    """

    paths: tuple[Path, ...]
    fmt: str
    fs: float | None
    notes: tuple[str, ...] = field(default_factory=tuple)

    def report(self) -> str:
        """Lines for the terminal: the files written and the sample rate."""
        rate = f" at {self.fs:g} Hz" if self.fs else " (continuous only)"
        return "\n".join(f"wrote {p} ({self.fmt}{rate})" for p in self.paths)


def linear_model(fit, *, use: str = "exported its linear part (the seven parameters); the "
                 "extensions are not in the matrices") -> tuple[QuarterCarParams, str | None]:
    """The seven parameters of a fit or parameter file, and a note when it has extensions.

    Parameters
    ----------
    fit : str, Path, dict or QuarterCarParams
        What :func:`qcar_id.structure.load_model` reads (a ``qcar-id fit --out``
        file, a parameter file, a preset).

    Returns
    -------
    params : QuarterCarParams
        SI units.
    note : str or None
        One line when the fit has nonlinear extensions: ``"FIT has extensions ...: "`` and
        ``use`` (what is done with its linear part).

    Raises
    ------
    ParameterError
        A file that is no fit or parameter set (exit 3).
    """
    from .structure import load_model

    p, structure = load_model(fit)
    if structure.is_linear:
        return p, None
    where = fit if isinstance(fit, (str, Path)) else "the fit"
    return p, f"{where} has extensions {','.join(structure.extensions)}: {use}"


def fit_sample_rate(fit) -> float | None:
    """The sample rate of the records a fit file was made from, Hz (``None``: not known).

    From ``provenance.inputs[*].sample_rate_hz`` of a ``qcar-id.fit/1`` file, when
    every record has the same one.
    """
    if not isinstance(fit, (str, Path)) or not Path(str(fit)).is_file():
        return None
    try:
        doc = json.loads(Path(fit).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    inputs = ((doc.get("provenance") or {}).get("inputs") or []) if isinstance(doc, dict) else []
    rates = {float(i["sample_rate_hz"]) for i in inputs
             if isinstance(i, dict) and isinstance(i.get("sample_rate_hz"), (int, float))}
    return rates.pop() if len(rates) == 1 else None


def _check_fs(fs) -> float | None:
    if fs is None:
        return None
    if not (isinstance(fs, (int, float)) and math.isfinite(fs) and fs > 0):
        raise UsageError.naming(f"{{fs}} must be a positive, finite sample rate in Hz, got {fs!r}",
                                "fs")
    return float(fs)


def model_matrices(params: QuarterCarParams, fs: float | None = None) -> dict[str, Any]:
    """The two-port quarter car, continuous and (given ``fs``) discrete, with signal names.

    Parameters
    ----------
    params : QuarterCarParams
        SI units.
    fs : float, optional
        Sample rate of the discrete model, Hz; ``None``: continuous only.

    Returns
    -------
    dict
        ``A`` (4x4), ``B`` (4x4), ``C`` (9x4), ``D`` (9x4): ``x' = A x + B u``,
        ``y = C x + D u``; with ``fs`` also ``Ad``, ``Bd``, ``Cd``, ``Dd``
        (``x[k+1] = Ad x[k] + Bd u[k]``, zero-order hold on every input), ``dt``
        (s) and ``fs`` (Hz); ``states``, ``inputs``, ``outputs`` (names) and
        ``state_units``, ``input_units``, ``output_units`` (SI).
    """
    fs = _check_fs(fs)
    A, B, C, D = state_space(params)
    out: dict[str, Any] = {
        "A": A, "B": B, "C": C, "D": D,
        "states": list(STATES), "inputs": list(INPUTS), "outputs": list(OUTPUTS),
        "state_units": [STATE_UNITS[s] for s in STATES],
        "input_units": [UNITS[u] for u in INPUTS],
        "output_units": [UNITS[y] for y in OUTPUTS],
    }
    if fs is not None:
        from scipy import signal

        Ad, Bd, Cd, Dd, dt = signal.cont2discrete((A, B, C, D), 1.0 / fs, method=DISCRETE_METHOD)
        out.update(Ad=Ad, Bd=Bd, Cd=Cd, Dd=Dd, dt=float(dt), fs=fs)
    return out


def to_control(params, fs: float | None = None):
    """The fitted quarter car as a python-control ``StateSpace`` with named signals.

    :func:`qcar_id.model.to_control` of a fit file's linear part.

    Parameters
    ----------
    params : QuarterCarParams, str or Path
        Parameters, or a fit/parameter file or preset (a fit with extensions gives its
        linear part).
    fs : float, optional
        Sample rate, Hz: a discrete system (zero-order hold, ``dt = 1/fs``);
        ``None``: continuous.

    Returns
    -------
    control.StateSpace
        Inputs ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N); outputs
        :data:`qcar_id.model.OUTPUTS`; states ``x_s v_s x_u v_u``; named ``quarter_car``.

    Raises
    ------
    UsageError
        python-control is not installed (exit 2).
    """
    from .model import to_control as _to_control

    if not isinstance(params, QuarterCarParams):
        params, _ = linear_model(params)
    return _to_control(params, _check_fs(fs))


# --- the estimator's step ----------------------------------------------------

def streaming_estimator(params: QuarterCarParams, name: str = "open-loop", *, fs: float,
                        settings=None, levels_from=None):
    """The estimator whose streaming ``step`` runs live and is exported as C.

    Parameters
    ----------
    params : QuarterCarParams
        The estimator's model of the car, SI units.
    name : {"open-loop", "kalman"}
        The open-loop inverse model (thesis sec. 3.2) or the steady-state Kalman filter
        (sec. 6.2).
    fs : float
        Sample rate, Hz.
    settings : EstimatorSettings, KalmanSettings or mapping, optional
        Defaults when ``None``.  A mapping (Kalman) holds option values of
        :func:`qcar_id.estimator.kalman.settings_from_options` (``noise_a_s``, m/s^2,
        ``road_rms``, m, ``fd_rms``, N, ...; ``None`` values are derived).  A Kalman filter
        with a fixed lag is refused (it answers late; the live loop and the C step are the
        filter).
    levels_from : Record or path, optional
        Kalman: the record (a path is read) whose acceleration spectra give the levels
        left ``None`` (noise, road and ``F_d`` RMS), as ``qcar-id evaluate`` derives them
        from the record it scores.

    Returns
    -------
    OpenLoopEstimator or KalmanEstimator

    Raises
    ------
    UsageError
        Unknown name, a Kalman filter whose levels are neither given nor derivable, a
        fixed lag.
    """
    fs = _check_fs(fs)
    if fs is None:
        raise UsageError.naming("the estimator's step needs the sample rate: give {fs}", "fs")
    if name == "open-loop":
        from .estimator.openloop import OpenLoopEstimator

        return OpenLoopEstimator(params, fs=fs, settings=settings)
    if name != "kalman":
        raise UsageError.naming(f"unknown estimator {name!r} for {{estimator}}; use open-loop "
                                "or kalman", "estimator")
    from collections.abc import Mapping

    from .estimator.kalman import KalmanEstimator, KalmanSettings, kalman_for_record

    if isinstance(settings, Mapping):  # option values, as qcar-id export and live give them
        from .estimator.kalman import settings_from_options

        settings, _ = settings_from_options(**settings)
    if levels_from is not None and not hasattr(levels_from, "channels"):
        from .records import read_record

        levels_from = read_record(levels_from)
    s = settings if settings is not None else KalmanSettings()
    if s.lag_s:
        raise UsageError(f"a fixed-lag Kalman smoother (lag {s.lag_s:g} s) has no real-time "
                         "step; use the filter (lag 0)")
    missing = [k for k in ("noise_a_s", "noise_a_u", "road_scale", "fd_scale")
               if getattr(s, k) is None]
    if levels_from is not None:
        if abs(levels_from.sample_rate_hz - fs) > 1e-9 * fs:
            raise UsageError.naming(f"{levels_from.label} is sampled at "
                                    f"{levels_from.sample_rate_hz:g} Hz, not at the {{fs}} "
                                    f"{fs:g} Hz the estimator runs at", "fs")
        return kalman_for_record(levels_from, params, s)
    if missing:
        raise UsageError.naming(
            "the Kalman estimator needs its levels: give {levels_from} (a record of the rig "
            "to derive them from) or " + ", ".join("{" + k + "}" for k in missing),
            "levels_from", *missing)
    return KalmanEstimator(params, fs=fs, settings=s)


def _c_num(x: float) -> str:
    r = repr(float(x))
    if not math.isfinite(x):
        raise UsageError(f"cannot write the non-finite coefficient {r} as C")
    return r if ("e" in r or "." in r) else r + ".0"


def _c_array(rows) -> str:
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    body = ",\n".join("    {" + ", ".join(_c_num(v) for v in row) + "}" for row in rows)
    return "{\n" + body + "\n}"


_C_DOC = """/* {what}
 *
 * Written by qcar-id {version} (qcar-id export --to c) from {source}.
 * Model: m_s={m_s!r} kg, m_u={m_u!r} kg, k_s={k_s!r} N/m, k_u={k_u!r} N/m,
 *        b_s={b_s!r} N s/m, b_u={b_u!r} N s/m, b_sf={b_sf!r} N s/m.
 * Sample rate {fs!r} Hz ({prefix}_FS_HZ): the step is only valid at this rate.
{notes} *
 * Inputs of a step, SI units: a_s, a_u (m/s^2, sprung and unsprung mass
 * accelerations), F_c (N, control force; 0 without one).
 * Outputs, out[0..3]: w (m), w_dot (m/s), F_t (N, dynamic tire force), F_d (N).
 * Lift-off: the tire leaves the road when {prefix}_STATIC_LOAD_N + F_t <= 0.
 *
 * C99, double precision, no allocation, no library calls: the state is one
 * struct the caller owns ({name}_state); {name}_reset() sets it to rest.
 * The same numbers as qcar-id's streaming step (tests/test_export.py).
 */
"""


def c_source(est, *, prefix: str = "qcar_est", source: str = "parameters",
             notes: tuple[str, ...] = ()) -> tuple[str, str]:
    """C99 header and source of an estimator's discrete step.

    Parameters
    ----------
    est : OpenLoopEstimator or KalmanEstimator
        From :func:`streaming_estimator` (fixed: its matrices are written as constants).
    prefix : str
        Prefix of every C name (a C identifier); the header is ``<prefix>.h``.
    source : str
        Where the parameters came from, for the header comment.
    notes : tuple of str
        Lines for the header comment (the linear part of a nonlinear fit).

    Returns
    -------
    header, source : str
        ``<prefix>.h`` declares ``<prefix>_state``, ``<prefix>_reset``,
        ``<prefix>_step`` (and for the Kalman filter ``<prefix>_predict``, the
        step of a lost sample); ``<prefix>.c`` defines them.
    """
    import re

    from . import __version__
    from .liftoff import static_load

    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", prefix):
        raise UsageError(f"C prefix {prefix!r} is not a C identifier")
    P = prefix.upper()
    p = est.params
    kind = getattr(est, "name", "")
    what = {"open-loop": "Open-loop disturbance estimator (inverse model, thesis sec. 3.2): "
                         + est.settings.describe(),
            "kalman": "Steady-state Kalman disturbance estimator (thesis sec. 6.2): "
                      + est.settings.describe()}.get(kind)
    if what is None:
        raise UsageError(f"no C step for estimator {kind!r}; use open-loop or kalman")
    note_lines = "".join(f" * Note: {n}\n" for n in notes)
    doc = _C_DOC.format(what=what, version=__version__, source=source, fs=est.fs, prefix=P,
                        notes=note_lines, name=prefix, **p.to_dict())
    guard = f"{P}_H_INCLUDED"
    common = (f"#define {P}_FS_HZ {_c_num(est.fs)}\n"
              f"#define {P}_STATIC_LOAD_N {_c_num(static_load(p))}\n")
    if kind == "open-loop":
        return _c_openloop(est, prefix, P, doc, guard, common)
    return _c_kalman(est, prefix, P, doc, guard, common)


def _c_openloop(est, prefix, P, doc, guard, common):
    secs = {k.upper(): v for k, v in est.stream_sections.items()}
    m_s, m_u, b_s, k_s, b_sf, b_u, k_u, far = est.stream_constants
    sizes = "".join(f"#define {P}_N{k} {len(v)}\n" for k, v in secs.items())
    header = doc + f"""#ifndef {guard}
#define {guard}

{common}{sizes}
/* Filter states, transposed direct form II: two doubles per second-order section.
 * hp_*: acceleration high-pass; i1_*: first integrators (velocities); i2_*:
 * second integrators (displacements); zinv: 1/(b_u s + k_u); last: {"Z_u' (far poles)" if far else "s I (exact form)"}. */
typedef struct {{
    double hp_s[2 * {P}_NHP], hp_u[2 * {P}_NHP];
    double i1_s[2 * {P}_NI], i1_u[2 * {P}_NI];
    double i2_s[2 * {P}_NI], i2_u[2 * {P}_NI];
    double zinv[2 * {P}_NZINV];
    double last[2 * {P}_NLAST];
}} {prefix}_state;

/* Rest: every filter state zero. */
void {prefix}_reset({prefix}_state *s);
/* One sample: accelerations a_s, a_u (m/s^2), control force F_c (N) in; out[4] =
 * w (m), w_dot (m/s), F_t (N), F_d (N).  For a lost sample, do not call it: hold
 * the last estimates (the open-loop filters have no model to predict with). */
void {prefix}_step({prefix}_state *s, double a_s, double a_u, double F_c, double out[4]);

#endif
"""
    coef = "".join(
        f"/* b0, b1, b2, a1, a2 per section */\nstatic const double {P}_{k}[{len(v)}][5] = "
        f"{_c_array(v)};\n" for k, v in secs.items())
    zx = ("sec(" + P + "_LAST, " + P + "_NLAST, s->last, x_u)" if far else
          "B_U * sec(" + P + "_LAST, " + P + "_NLAST, s->last, v_u) + K_U * x_u")
    source = doc + f"""#include "{prefix}.h"

{coef}
#define M_S {_c_num(m_s)}
#define M_U {_c_num(m_u)}
#define B_S {_c_num(b_s)}
#define K_S {_c_num(k_s)}
#define B_SF {_c_num(b_sf)}
#define B_U {_c_num(b_u)}
#define K_U {_c_num(k_u)}

static double sec(const double c[][5], int n, double *st, double x)
{{
    int i;
    for (i = 0; i < n; i++) {{
        double y = c[i][0] * x + st[2 * i];
        st[2 * i] = c[i][1] * x - c[i][3] * y + st[2 * i + 1];
        st[2 * i + 1] = c[i][2] * x - c[i][4] * y;
        x = y;
    }}
    return x;
}}

static void zero(double *v, int n)
{{
    int i;
    for (i = 0; i < n; i++) v[i] = 0.0;
}}

void {prefix}_reset({prefix}_state *s)
{{
    zero(s->hp_s, 2 * {P}_NHP); zero(s->hp_u, 2 * {P}_NHP);
    zero(s->i1_s, 2 * {P}_NI); zero(s->i1_u, 2 * {P}_NI);
    zero(s->i2_s, 2 * {P}_NI); zero(s->i2_u, 2 * {P}_NI);
    zero(s->zinv, 2 * {P}_NZINV); zero(s->last, 2 * {P}_NLAST);
}}

void {prefix}_step({prefix}_state *s, double a_s, double a_u, double F_c, double out[4])
{{
    double af_s = sec({P}_HP, {P}_NHP, s->hp_s, a_s);
    double af_u = sec({P}_HP, {P}_NHP, s->hp_u, a_u);
    double v_s = sec({P}_I, {P}_NI, s->i1_s, af_s);
    double v_u = sec({P}_I, {P}_NI, s->i1_u, af_u);
    double x_s = sec({P}_I, {P}_NI, s->i2_s, v_s);
    double x_u = sec({P}_I, {P}_NI, s->i2_u, v_u);
    double F_s = B_S * (v_u - v_s) + K_S * (x_u - x_s);
    double F_d = M_S * af_s + B_SF * v_s - F_s - F_c;
    double F_t = M_U * af_u + F_s + F_c;
    double w = sec({P}_ZINV, {P}_NZINV, s->zinv, F_t) + x_u;
    double zx = {zx};
    out[0] = w;
    out[1] = (F_t + zx - K_U * w) / B_U;
    out[2] = F_t;
    out[3] = F_d;
}}
"""
    return header, source


def _c_kalman(est, prefix, P, doc, guard, common):
    n = est.n_states
    d = est.design
    M = est.step_matrix                                  # [z; x-next] = M [x-; a_s; a_u; F_c]
    states = ", ".join(d.states)
    header = doc + f"""#ifndef {guard}
#define {guard}

{common}#define {P}_NX {n}

/* The prior state estimate x-[k] (before sample k), SI units by state:
 * {states}. */
typedef struct {{
    double x[{P}_NX];
}} {prefix}_state;

/* The prior mean: every state zero. */
void {prefix}_reset({prefix}_state *s);
/* One sample: accelerations a_s, a_u (m/s^2), control force F_c (N) in; out[4] =
 * the posterior w (m), w_dot (m/s), F_t (N), F_d (N) of this sample. */
void {prefix}_step({prefix}_state *s, double a_s, double a_u, double F_c, double out[4]);
/* A lost sample: predict without a measurement (x- <- Ad x- + Bd F_c); out[4] = the
 * prior estimates of the lost sample. */
void {prefix}_predict({prefix}_state *s, double F_c, double out[4]);

#endif
"""
    source = doc + f"""#include "{prefix}.h"

/* [w, w_dot, F_t, F_d, x-next] = M [x-, a_s, a_u, F_c] (the closed-loop filter) */
static const double {P}_M[{M.shape[0]}][{M.shape[1]}] = {_c_array(M)};
/* prediction without a measurement: x-next = Ad x- + Bd F_c */
static const double {P}_AD[{n}][{n}] = {_c_array(d.Ad)};
static const double {P}_BD[{n}] = {{{", ".join(_c_num(v) for v in np.ravel(d.Bd))}}};
/* the estimates from the state: [w, w_dot, F_t, F_d] = H x */
static const double {P}_H[4][{n}] = {_c_array(d.H[:4])};

void {prefix}_reset({prefix}_state *s)
{{
    int i;
    for (i = 0; i < {P}_NX; i++) s->x[i] = 0.0;
}}

void {prefix}_step({prefix}_state *s, double a_s, double a_u, double F_c, double out[4])
{{
    double v[{P}_NX + 3];
    int i, j;
    for (i = 0; i < {P}_NX; i++) v[i] = s->x[i];
    v[{P}_NX] = a_s;
    v[{P}_NX + 1] = a_u;
    v[{P}_NX + 2] = F_c;
    for (i = 0; i < 4 + {P}_NX; i++) {{
        double acc = 0.0;
        for (j = 0; j < {P}_NX + 3; j++) acc += {P}_M[i][j] * v[j];
        if (i < 4) out[i] = acc; else s->x[i - 4] = acc;
    }}
}}

void {prefix}_predict({prefix}_state *s, double F_c, double out[4])
{{
    double x[{P}_NX];
    int i, j;
    for (i = 0; i < 4; i++) {{
        double acc = 0.0;
        for (j = 0; j < {P}_NX; j++) acc += {P}_H[i][j] * s->x[j];
        out[i] = acc;
    }}
    for (i = 0; i < {P}_NX; i++) {{
        double acc = {P}_BD[i] * F_c;
        for (j = 0; j < {P}_NX; j++) acc += {P}_AD[i][j] * s->x[j];
        x[i] = acc;
    }}
    for (i = 0; i < {P}_NX; i++) s->x[i] = x[i];
}}
"""
    return header, source


# --- the files ----------------------------------------------------------------

def _py_matrix(a) -> str:
    return "np.array(" + json.dumps(np.asarray(a, dtype=float).tolist()) + ")"


def _control_file(m: dict[str, Any], source: str, notes: tuple[str, ...]) -> str:
    from . import __version__

    lines = [f'"""The quarter car of {source} as python-control StateSpace objects.',
             "",
             f"Written by qcar-id {__version__} (qcar-id export --to control). SI units:",
             "inputs " + ", ".join(f"{n} ({u})" for n, u in zip(m["inputs"], m["input_units"], strict=True)) + ";",
             "outputs " + ", ".join(f"{n} ({u})" for n, u in zip(m["outputs"], m["output_units"], strict=True)) + ";",
             "states " + ", ".join(f"{n} ({u})" for n, u in zip(m["states"], m["state_units"], strict=True)) + ".",
             *(f"Note: {n}" for n in notes),
             '"""', "", "import control", "import numpy as np", "",
             f"NAMES = dict(inputs={m['inputs']!r}, outputs={m['outputs']!r},",
             f"             states={m['states']!r}, name='quarter_car')", "",
             "# continuous: x' = A x + B u, y = C x + D u"]
    for k in "ABCD":
        lines.append(f"{k} = {_py_matrix(m[k])}")
    lines.append("sys_c = control.ss(A, B, C, D, **NAMES)")
    if "Ad" in m:
        lines += ["", f"# discrete at {m['fs']!r} Hz, zero-order hold: x[k+1] = Ad x[k] + Bd u[k]",
                  f"FS_HZ = {m['fs']!r}"]
        for k in ("Ad", "Bd", "Cd", "Dd"):
            lines.append(f"{k} = {_py_matrix(m[k])}")
        lines.append("sys_d = control.ss(Ad, Bd, Cd, Dd, 1.0 / FS_HZ, **NAMES)")
    return "\n".join(lines) + "\n"


def _json_doc(m: dict[str, Any], p: QuarterCarParams, source: str, notes) -> dict[str, Any]:
    from . import __version__
    from .params import PARAM_UNITS

    sig = {k: [{"name": n, "unit": u} for n, u in zip(m[k], m[k[:-1] + "_units"], strict=True)]
           for k in ("states", "inputs", "outputs")}
    doc: dict[str, Any] = {
        "schema": "qcar-id.export/1", "source": source, "qcar_id_version": __version__,
        "parameters": p.to_dict(), "units": dict(PARAM_UNITS), **sig,
        "continuous": {k: np.asarray(m[k]).tolist() for k in "ABCD"},
        "notes": list(notes),
    }
    if "Ad" in m:
        doc["discrete"] = {"fs_hz": m["fs"], "dt_s": m["dt"], "method": DISCRETE_METHOD,
                           **{k: np.asarray(m[k + "d"]).tolist() for k in "ABCD"}}
    return doc


def _write_mat(path: Path, m: dict[str, Any], p: QuarterCarParams, source: str, notes) -> None:
    from scipy import io

    def cell(names):  # a MATLAB cell array of strings
        return np.array(list(names), dtype=object).reshape(-1, 1)

    data: dict[str, Any] = {k: np.asarray(m[k], dtype=float) for k in "ABCD"}
    for k in ("states", "inputs", "outputs"):
        data[k] = cell(m[k])
        data[k[:-1] + "_units"] = cell(m[k[:-1] + "_units"])
    data["params"] = {k: float(v) for k, v in p.to_dict().items()}
    data["source"] = source
    data["notes"] = cell(notes) if notes else np.zeros((0, 1), dtype=object)
    if "Ad" in m:
        data.update({k: np.asarray(m[k], dtype=float) for k in ("Ad", "Bd", "Cd", "Dd")})
        data["fs"] = float(m["fs"])
        data["Ts"] = float(m["dt"])
        data["discretization"] = DISCRETE_METHOD
    io.savemat(path, data, appendmat=False, do_compression=True, oned_as="column")


_SUFFIX = {"mat": ".mat", "control": ".py", "json": ".json"}


def export_fit(fit, to: str, out: str | Path | None = None, *, fs: float | None = None,
               estimator: str = "open-loop", settings=None, levels_from=None,
               force: bool = False) -> ExportResult:
    """Write the fitted model (or its estimator's C step) for another tool.

    Parameters
    ----------
    fit : str or Path
        A fit result (``qcar-id fit --out``), parameter file or preset.
    to : {"mat", "control", "json", "c"}
        ``mat``: a MATLAB file (``A B C D``, ``Ad Bd Cd Dd``, ``Ts``, ``fs``, the
        names and units as cell arrays, ``params``); ``control``: a Python file
        that rebuilds the python-control ``StateSpace`` objects ``sys_c`` (and
        ``sys_d``); ``json``: the matrices in JSON (``qcar-id.export/1``); ``c``:
        ``OUT.h`` and ``OUT.c``, the estimator's discrete step.
    out : str or Path, optional
        Output file (for ``c``: the path without suffix, or with ``.c`` / ``.h``).
        Default: the fit's name with ``_model.mat`` / ``_model.py`` / ``_model.json``
        / ``_<estimator>`` in the working folder.
    fs : float, optional
        Sample rate of the discrete model and the step, Hz.  Default: the rate of the
        records the fit was made from, when its file says so.
    estimator : {"open-loop", "kalman"}
        ``c`` only: whose step.
    settings : EstimatorSettings, KalmanSettings or mapping, optional
        ``c`` only: the estimator's settings (:func:`streaming_estimator`).
    levels_from : Record or path, optional
        ``c`` with ``kalman``: the record to derive the filter's levels from.
    force : bool
        Replace existing outputs.

    Returns
    -------
    ExportResult

    Raises
    ------
    UsageError
        Unknown ``to``, no sample rate for ``c``, outputs that exist (exit 2).
    ParameterError
        A file that is no fit or parameter set (exit 3).
    """
    from ._io import all_or_none, atomic_path, check_output, write_text_atomic

    if to not in EXPORT_FORMATS:
        raise UsageError.naming(f"unknown export format {to!r} for {{to}}; use "
                                f"{', '.join(EXPORT_FORMATS)}", "to")
    p, note = linear_model(fit)
    notes = (note,) if note else ()
    fs = _check_fs(fs) if fs is not None else fit_sample_rate(fit)
    source = str(fit) if isinstance(fit, (str, Path)) else "parameters"
    stem = Path(str(fit)).stem if isinstance(fit, (str, Path)) else "model"
    if to == "c":
        if fs is None:
            raise UsageError.naming("the C step needs a sample rate: give {fs} (the fit file "
                                    "does not name the rate of its records)", "fs")
        base = Path(out) if out is not None else Path(f"{stem}_{estimator.replace('-', '')}")
        if base.suffix in (".c", ".h"):
            base = base.with_suffix("")
        prefix = "qcar_" + ("kalman" if estimator == "kalman" else "openloop")
        paths = (base.with_suffix(".h"), base.with_suffix(".c"))
        for path in paths:
            check_output(path, force=force)
        est = streaming_estimator(p, estimator, fs=fs, settings=settings, levels_from=levels_from)
        header, src = c_source(est, prefix=prefix, source=source, notes=notes)
        # the source includes "<prefix>.h": the header's name is the prefix's, whatever OUT says
        src = src.replace(f'#include "{prefix}.h"', f'#include "{paths[0].name}"')
        with all_or_none(*paths):
            write_text_atomic(paths[0], header, force=force)
            write_text_atomic(paths[1], src, force=force)
        return ExportResult(paths, to, fs, notes)
    path = Path(out) if out is not None else Path(f"{stem}_model{_SUFFIX[to]}")
    check_output(path, force=force)
    m = model_matrices(p, fs)
    if fs is None:
        notes += ("no sample rate (give --fs): the continuous model only",)
    if to == "mat":
        with atomic_path(path, force=force) as tmp:
            _write_mat(tmp, m, p, source, notes)
    elif to == "json":
        from ._io import dumps

        write_text_atomic(path, dumps(_json_doc(m, p, source, notes)) + "\n", force=force)
    else:
        write_text_atomic(path, _control_file(m, source, notes), force=force)
    return ExportResult((path,), to, fs, notes)
