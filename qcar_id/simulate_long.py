"""``simulate random`` for long records: simulated and written chunk by chunk.

The record file's datasets are created with their final shape (chunked,
gzip, as :func:`qcar_id.records.write_records` writes them) and filled chunk
by chunk while the exact simulation carries its state
(:func:`qcar_id.excitation.shaped_chunks`); the sensor effects follow in the
order of :func:`qcar_id.simulate.apply_sensors`: AC coupling (``sosfilt``
with its state carried) and bias in the first pass, then the noise of each
noisy channel (its level needs the whole channel's RMS, so it is a second
pass over the file, drawing from the sensor stream in the one-shot order),
then the ADC quantisation.  The file is written atomically (temporary file,
then rename), and equals the one-shot :func:`~qcar_id.simulate.random_record`
to rounding (the RMS summed chunk by chunk).  Memory: a few chunks, not the record.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from .errors import UsageError
from .params import QuarterCarParams
from .simulate import (
    _POSITION_CHANNELS,
    _RECORD_CHANNELS,
    RandomSettings,
    SensorSettings,
    _random_setup,
)

__all__ = ["LONG_SAMPLES", "write_random_record"]

#: ``qcar-id simulate random`` writes records longer than this (samples) chunk by chunk.
LONG_SAMPLES = 1 << 20
#: Samples simulated and written at once.
CHUNK = 1 << 18


def write_random_record(path: str | Path, p: QuarterCarParams,
                        settings: RandomSettings = RandomSettings(),
                        sensors: SensorSettings = SensorSettings(), *, positions: bool = False,
                        force: bool = False, root_attrs: dict[str, Any] | None = None,
                        chunk: int = CHUNK) -> int:
    """Simulate :func:`~qcar_id.simulate.random_record` and write it to ``path`` in chunks.

    Parameters
    ----------
    path : str or Path
        Output HDF5 file (a root record); never replaced unless ``force``.
    p : QuarterCarParams
        The (linear) car, SI.
    settings, sensors
        As :func:`~qcar_id.simulate.random_record`.
    positions : bool
        Also record ``x_s``, ``x_u`` (m).
    force : bool
        Replace an existing file.
    root_attrs : dict, optional
        Extra root attributes (``command``...).
    chunk : int
        Samples per chunk.

    Returns
    -------
    int
        Samples written.
    """
    import h5py
    from scipy import signal

    from . import __version__
    from ._io import atomic_path
    from .excitation import shaped_chunks
    from .records import CHANNEL_UNITS, SCHEMA

    wf, ff, rng_x, rng_s, gen = _random_setup(settings)
    fs = float(settings.fs)
    names = _RECORD_CHANNELS + (_POSITION_CHANNELS if positions else ())
    noisy = tuple(sensors.noise_channels) if sensors.noise else ()
    for c in noisy:
        if c not in names:
            raise UsageError(f"noise channel {c!r} is not simulated (positions need positions=True)")
    sos = None
    if sensors.ft_ac_hz:
        if not sensors.ft_ac_hz < fs / 2:
            raise UsageError(f"F_t AC-coupling corner {sensors.ft_ac_hz!r} Hz must lie below "
                             f"fs/2 = {fs / 2:g} Hz")
        sos = signal.butter(1, sensors.ft_ac_hz, btype="highpass", fs=fs, output="sos")
    n = int(round(settings.duration_s * fs))
    attrs = {"generator": json.dumps(gen), "params": json.dumps(p.to_dict()),
             "sensors": json.dumps(asdict(sensors))}
    with atomic_path(path, force=force) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["schema"] = SCHEMA
        f.attrs["qcar_id_version"] = __version__
        for k, v in (root_attrs or {}).items():
            f.attrs[k] = v if isinstance(v, (str, int, float)) else json.dumps(v)
        f.attrs["sample_rate_hz"] = fs
        for k, v in attrs.items():
            f.attrs[k] = v
        ds = {}
        for c in names:
            ds[c] = f.create_dataset(c, shape=(n,), dtype="f8", chunks=(min(n, 1 << 15),),
                                     compression="gzip", compression_opts=4, shuffle=True)
            ds[c].attrs["units"] = CHANNEL_UNITS[c]
        if sos is not None:
            ds["F_t"].attrs["ac_coupling_hz"] = float(sensors.ft_ac_hz)
        sumsq = dict.fromkeys(noisy, 0.0)
        zi = np.zeros((sos.shape[0], 2)) if sos is not None else None
        bias = {"a_s": sensors.bias_a_s, "a_u": sensors.bias_a_u}
        for a, out in shaped_chunks(p, fs=fs, duration_s=settings.duration_s, w_filter=wf,
                                    fd_filter=ff, oversample=settings.oversample, rng=rng_x,
                                    chunk=chunk):
            for c in names:
                x = np.array(out[c], dtype=float)
                if c in sumsq:
                    sumsq[c] += float(np.sum(x**2))  # the clean channel's, as apply_sensors
                if c == "F_t" and sos is not None:
                    x, zi = signal.sosfilt(sos, x, zi=zi)
                if c in bias:
                    x = x + bias[c]
                _finite(x, c, a)
                ds[c][a:a + x.size] = x
        step = ds[names[0]].chunks[0] * max(1, chunk // ds[names[0]].chunks[0])
        for c in noisy:  # one channel after the other: the one-shot order of the draws
            scale = sensors.noise * float(np.sqrt(sumsq[c] / n))
            for a in range(0, n, step):
                x = ds[c][a:a + step]
                ds[c][a:a + x.size] = x + scale * rng_s.standard_normal(x.size)
        if sensors.adc_bits:
            q = 2 * sensors.adc_full_scale / 2**sensors.adc_bits
            for c in ("a_s", "a_u"):
                for a in range(0, n, step):
                    x = ds[c][a:a + step]
                    ds[c][a:a + x.size] = np.clip(np.round(x / q) * q, -sensors.adc_full_scale,
                                                  sensors.adc_full_scale - q)
    return n


def _finite(x: np.ndarray, c: str, a: int) -> None:
    """Never write a file that read_record would reject."""
    if not np.all(np.isfinite(x)):
        i = int(np.argmax(~np.isfinite(x)))
        raise UsageError(f"channel {c}: non-finite value {float(x[i])!r} at index {a + i}")
