"""The unit of each column of a batch table, for the CSV header (docs/formats.md, CSV files).

The Parquet tables keep bare names (typed columns, read back by name); the CSV beside them
names each column ``"name [unit]"`` with :func:`qcar_id._io.with_units`.  Units follow the
column's name: the record schema for ``rms_<channel>``, :data:`qcar_id.params.PARAM_UNITS`
for a parameter and its ``_se``/``_lo``/``_hi``/``_true``, ``<p>/kg`` for the scale-free
ratios ``<p>_m_s``, the times (``wall_s``, ``duration_s``...) and the suffixes ``_hz``,
``_db``, ``_percent``.  Flags and
ratios are ``1``; text columns and counts (``samples``, ``iterations``, ``seed``) keep
their bare names.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["table_units"]

#: Columns that are a flag or a dimensionless ratio.
_ONE = {"success", "scale_identified", "condition_number", "sigma2", "liftoff_fraction"}
#: Columns in seconds (a suffix rule would take ``a_s`` or ``m_s`` for one).
_SECONDS = {"wall_s", "cpu_s", "duration_s", "skip_s", "solve_s"}
#: Suffixes of flag columns (``a_s_white``, ``k_s_covered``).
_ONE_SUFFIXES = ("_white", "_covered")


def _param_unit(name: str) -> str | None:
    from ..params import PARAM_NAMES, PARAM_UNITS

    if name in PARAM_UNITS:
        return PARAM_UNITS[name]
    if name.endswith("_m_s") and name[:-4] in PARAM_NAMES[1:]:
        p = name[:-4]
        return "1" if p == "m_u" else f"{PARAM_UNITS[p]}/kg"
    return None


def table_units(columns: Iterable[str]) -> dict[str, str]:
    """SI unit of each column of a batch table that has one.

    Parameters
    ----------
    columns : iterable of str
        Column names of :func:`qcar_id.batch.items_table` (any job kind).

    Returns
    -------
    dict of str to str
        Column name to unit (``s``, ``Hz``, ``dB``, ``%``, ``m/s^2``, ``N/m``, ``1``...);
        columns without a unit are left out.
    """
    from ..records import CHANNEL_UNITS

    out: dict[str, str] = {}
    for c in columns:
        base = c
        for suffix in ("_se", "_lo", "_hi", "_true"):
            if c.endswith(suffix) and _param_unit(c[: -len(suffix)]):
                base = c[: -len(suffix)]
                break
        unit = _param_unit(base)
        if unit is None:
            if c in _ONE or c.endswith(_ONE_SUFFIXES):
                unit = "1"
            elif c.startswith("rms_") and c[4:] in CHANNEL_UNITS:
                unit = CHANNEL_UNITS[c[4:]]
            elif c.endswith("_percent"):
                unit = "%"
            elif c.endswith("_db"):
                unit = "dB"
            elif c.endswith("_hz"):
                unit = "Hz"
            elif c in _SECONDS:
                unit = "s"
        if unit is not None:
            out[c] = unit
    return out
