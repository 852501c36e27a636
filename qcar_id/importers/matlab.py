"""MATLAB ``.mat`` files: v4/v5/v7 through :func:`scipy.io.loadmat`, v7.3 (HDF5) through h5py.

Quirks handled:

* every MATLAB vector is 2-D, ``(1, N)`` or ``(N, 1)``; both are one column.
  A matrix ``(N, k)`` with ``k < N`` gives the columns ``name(:,1)`` ...;
* structs nest (``meas.body.acc``); struct arrays and cells are indexed
  1-based (``s(2).acc``);
* dSpace ControlDesk / MATLAB-export records are one struct with ``X`` (the
  time raster(s), ``Name``/``Data``) and ``Y`` (a struct array of signals,
  ``Name``/``Data``, optional ``Unit`` and ``XIndex``); each ``Y`` signal is a
  column named by its ``Name`` (a Simulink path such as
  ``"Model Root/Plant/acc_s"``), reachable by its last path part too, with
  ``X.Data`` as its time;
* v7.3 files are HDF5 with a 512-byte MATLAB header: arrays are stored
  transposed (column-major), ``MATLAB_class`` says ``double``/``char``/
  ``struct``/``cell``, char arrays are uint16 codes, and struct-array fields
  and cells are datasets of object references into ``#refs#``;
* a scalar ``fs``/``Fs``/``sample_rate_hz`` (Hz) or ``dt``/``Ts`` (s) is taken
  as the sample rate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .table import Column, SourceTable

__all__ = ["is_mat73", "read_mat"]

_RATE_NAMES = {"fs", "Fs", "FS", "sample_rate", "sample_rate_hz", "SampleRate", "samplerate"}
_DT_NAMES = {"dt", "Ts", "ts", "sample_interval", "SampleTime"}


def is_mat73(path: Path) -> bool:
    """Whether ``path`` carries MATLAB's v7.3 header (an HDF5 file with a 512-byte user block)."""
    with open(path, "rb") as fh:
        head = fh.read(128)
    return head.startswith(b"MATLAB 7.3")


def _load_v5(path: Path) -> tuple[dict[str, Any], str]:
    import scipy.io

    try:
        with open(path, "rb") as fh:
            head = fh.read(116)
        m = scipy.io.loadmat(path, simplify_cells=True)
    except (ValueError, TypeError, OSError, NotImplementedError) as exc:
        raise InputError(f"{path}: cannot read as a MATLAB file: {exc}") from None
    fmt = "MATLAB v5" if head[:10] == b"MATLAB 5.0" else "MATLAB v4"
    return {k: v for k, v in m.items() if not k.startswith("__")}, fmt


def _h5_to_py(f, obj) -> Any:
    """A MATLAB v7.3 HDF5 object as loadmat(simplify_cells=True) would give it."""
    import h5py

    cls = obj.attrs.get("MATLAB_class", b"")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if isinstance(obj, h5py.Group):
        fields = {k: obj[k] for k in obj.keys()}
        refs = [v for v in fields.values() if isinstance(v, h5py.Dataset) and v.dtype.kind == "O"]
        if fields and len(refs) == len(fields) and len({v.shape for v in refs}) == 1:
            # a struct array: each field holds one reference per element
            shape = refs[0].shape
            n = int(np.prod(shape))
            return [{k: _h5_to_py(f, f[np.asarray(v[()]).reshape(-1, order="F")[i]])
                     for k, v in fields.items()} for i in range(n)]
        return {k: _h5_to_py(f, v) for k, v in fields.items()}
    if "MATLAB_empty" in obj.attrs:
        return None
    data = obj[()]
    if obj.dtype.kind == "O":  # cell array of references
        flat = np.asarray(data).reshape(-1, order="F")
        items = [_h5_to_py(f, f[r]) for r in flat]
        return items[0] if len(items) == 1 else items
    if cls == "char":
        return "".join(chr(c) for c in np.asarray(data).reshape(-1, order="F"))
    if obj.dtype.kind not in "fiub":
        return None
    return np.asarray(data).T.squeeze() if np.ndim(data) else np.asarray(data)


def _load_v73(path: Path) -> dict[str, Any]:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return {k: _h5_to_py(f, f[k]) for k in f.keys() if not k.startswith("#")}
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: cannot read as a MATLAB v7.3 file: {exc}") from None


def _is_dspace(v: Any) -> bool:
    if not isinstance(v, dict) or "Y" not in v or "X" not in v:
        return False
    ys = v["Y"] if isinstance(v["Y"], list) else [v["Y"]]
    return all(isinstance(y, dict) and "Name" in y and "Data" in y for y in ys)


class _Flat:
    def __init__(self) -> None:
        self.columns: list[Column] = []
        self.aliases: dict[str, str] = {}
        self.rate: float | None = None
        self.notes: list[str] = []
        self._taken: set[str] = set()

    def add(self, name: str, data, units=None, time=None) -> None:
        if name in self._taken:
            k = 2
            while f"{name} ({k})" in self._taken:
                k += 1
            self.notes.append(f"repeated name {name!r} read as '{name} ({k})'")
            name = f"{name} ({k})"
        self._taken.add(name)
        self.columns.append(Column(name, np.asarray(data, dtype=float).reshape(-1), units, time))

    def walk(self, name: str, v: Any) -> None:
        if isinstance(v, dict):
            if _is_dspace(v):
                self.dspace(name, v)
                return
            for k, x in v.items():
                self.walk(f"{name}.{k}" if name else k, x)
        elif isinstance(v, list):
            for i, x in enumerate(v):
                self.walk(f"{name}({i + 1})", x)
        elif isinstance(v, np.ndarray) and v.dtype.kind in "fiub":
            a = np.squeeze(v)
            if a.ndim == 0 or a.size == 1:
                base = name.rsplit(".", 1)[-1]
                x = float(a.reshape(-1)[0]) if a.size else float("nan")
                if base in _RATE_NAMES and x > 0:
                    self.rate = x
                elif base in _DT_NAMES and x > 0:
                    self.rate = 1.0 / x
            elif a.ndim == 1:
                self.add(name, a)
            elif a.ndim == 2:
                cols = a if a.shape[0] >= a.shape[1] else a.T
                for j in range(cols.shape[1]):
                    self.add(f"{name}(:,{j + 1})", cols[:, j])
            else:
                self.notes.append(f"variable {name!r} of shape {v.shape} skipped (not a vector "
                                  "or a matrix)")
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            base = name.rsplit(".", 1)[-1]
            if base in _RATE_NAMES and v > 0:
                self.rate = float(v)
            elif base in _DT_NAMES and v > 0:
                self.rate = 1.0 / float(v)

    def dspace(self, name: str, v: dict) -> None:
        xs = v["X"] if isinstance(v["X"], list) else [v["X"]]
        ys = v["Y"] if isinstance(v["Y"], list) else [v["Y"]]
        times = [np.asarray(x.get("Data"), dtype=float).reshape(-1) if isinstance(x, dict)
                 else None for x in xs]
        last: dict[str, list[str]] = {}
        for y in ys:
            sig = str(y.get("Name", "")).strip().strip('"')
            xi = y.get("XIndex", 1)
            try:
                t = times[int(np.asarray(xi).reshape(-1)[0]) - 1]
            except (IndexError, ValueError, TypeError):
                t = times[0]
            unit = y.get("Unit")
            unit = unit.strip() if isinstance(unit, str) and unit.strip() else None
            data = np.asarray(y["Data"])
            if data.dtype.kind not in "fiub" or np.squeeze(data).ndim != 1:
                self.notes.append(f"dSpace signal {sig!r} skipped (not a numeric vector)")
                continue
            before = len(self.columns)
            self.add(sig, np.squeeze(data), unit, t)
            full = self.columns[before].name
            last.setdefault(full.rsplit("/", 1)[-1], []).append(full)
        for short, fulls in last.items():
            if len(fulls) == 1 and short != fulls[0]:
                self.aliases[short] = fulls[0]


def read_mat(path: str | Path) -> SourceTable:
    """Read a MATLAB ``.mat`` file (v4, v5, v7 or v7.3).

    Returns
    -------
    SourceTable
        One column per numeric vector (struct fields dotted, matrices by column,
        dSpace signals by ``Name``).
    """
    path = Path(path)
    if is_mat73(path):
        tree, fmt = _load_v73(path), "MATLAB v7.3 (HDF5)"
    else:
        tree, fmt = _load_v5(path)
    flat = _Flat()
    for k, v in tree.items():
        flat.walk(k, v)
    if not flat.columns:
        raise InputError(f"{path}: cannot read: the {fmt} file holds no numeric vectors "
                         f"(variables: {', '.join(tree) or 'none'})")
    return SourceTable(path, fmt, tuple(flat.columns), flat.rate, flat.aliases, tuple(flat.notes))
