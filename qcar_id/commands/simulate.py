"""``qcar-id simulate random|sweep|road``: synthetic records in the record schema."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(help="Simulate synthetic records (exact simulation, seeded).",
                  no_args_is_help=True)

_PARAMS = typer.Option("thesis", "--params", help="Parameter preset or JSON file of the car (with \"model\": the extended car, docs/extensions.md).")
_SEED = typer.Option(0, "--seed", help="Seed of excitation and sensor noise.")
_FS = typer.Option(None, "--fs", help="Sample rate, Hz (default 1000, or the --like record's).")
_NOISE = typer.Option(0.0, "--noise", help="Sensor white noise, fraction of channel RMS (0.01 = 1 %).")
_NOISE_CH = typer.Option("a_s,a_u", "--noise-channels", help="Comma-separated channels that get the noise.")
_BIAS_S = typer.Option(0.0, "--bias-a-s", help="Accelerometer bias on a_s, m/s^2.")
_BIAS_U = typer.Option(0.0, "--bias-a-u", help="Accelerometer bias on a_u, m/s^2.")
_FT_AC = typer.Option(None, "--ft-ac-hz", help="AC coupling of F_t: first-order high-pass corner, Hz.")
_ADC = typer.Option(None, "--adc-bits", help="ADC quantisation of the accelerometers, bits.")
_ADC_FS = typer.Option(5.0, "--adc-full-scale-g", help="ADC full scale, +- g.")
_ENC = typer.Option(None, "--encoder-m", help="Resolution of the position encoders on w, x_s, "
                    "x_u, m (e.g. 1e-6; default: not quantised).")
_FORCE = typer.Option(False, "--force", help="Replace OUT if it exists.")
_LIKE = typer.Option(None, "--like", help="A measured record file (qcar-id import): repeat its "
                     "channels' low-pass, derivations and F_t AC coupling, and its sample rate (default: "
                     "none, the channels as simulated).")
_LOWPASS = typer.Option(None, "--lowpass", help="CHANNEL=HZ: the import's zero-phase low-pass "
                        "of a channel (repeatable).")
_DERIVE = typer.Option(None, "--derive", help="CHANNEL=FROM: the channel derived as the import "
                       "does (w_dot=w, a_s=x_s, a_u=x_u; repeatable).")


def _pairs(values, option: str, number: bool):
    from ..errors import UsageError

    out = []
    for v in values or ():
        ch, sep, val = v.partition("=")
        if not sep or not ch.strip() or not val.strip():
            raise UsageError(f"{option} {v!r}: give CHANNEL=" + ("HZ" if number else "FROM"))
        if number:
            try:
                val = float(val)
            except ValueError:
                raise UsageError(f"{option} {v}: not a number") from None
        out.append((ch.strip(), val if number else val.strip()))
    return tuple(out)


def _chain(like, lowpass, derive, fs, ft_ac_hz):
    """The import chain of ``--like``/``--lowpass``/``--derive`` (the explicit ones on top),
    the sample rate (``--fs``, else the ``--like`` record's, else 1000 Hz), the F_t AC
    coupling (``--ft-ac-hz``, else the ``--like`` record's) and whether to write the
    positions (the chain needs them, or the ``--like`` record has them)."""
    from ..simulate import ImportChain
    from ._common import note

    chain = ImportChain(_pairs(lowpass, "--lowpass", True), _pairs(derive, "--derive", False))
    positions = False
    if like is not None:
        from ..errors import RecordError
        from ..records import read_records

        recs = read_records(like)  # a rig's runs, all imported the same way
        seen = [(r, ImportChain.like(r)) for r in recs]
        rec, (base, ac, notes) = seen[0]
        for r, (c, a, _) in seen[1:]:
            if (c, a, r.sample_rate_hz) != (base, ac, rec.sample_rate_hz):
                raise RecordError(
                    f"--like {like}: its records {rec.label} and {r.label} went through "
                    f"different chains ({base.describe()}, F_t AC {ac}, {rec.sample_rate_hz:g} "
                    f"Hz; {c.describe()}, F_t AC {a}, {r.sample_rate_hz:g} Hz); give a file "
                    "of one record")
        for text in notes:
            note(text)
        chain = base.merged(chain)
        fs = rec.sample_rate_hz if fs is None else fs
        ft_ac_hz = ac if ft_ac_hz is None else ft_ac_hz
        positions = "x_s" in rec or "x_u" in rec
    return chain, (1000.0 if fs is None else fs), ft_ac_hz, positions or chain.positions


def _sensors(noise, noise_channels, bias_a_s, bias_a_u, ft_ac_hz, adc_bits, adc_fs_g,
             encoder_m=None):
    from ..simulate import G0, SensorSettings
    from ._common import parse_list

    chans = parse_list(noise_channels, "--noise-channels", empty_ok=True)
    return SensorSettings(noise=noise, noise_channels=chans, bias_a_s=bias_a_s, bias_a_u=bias_a_u,
                          ft_ac_hz=ft_ac_hz, adc_bits=adc_bits, adc_full_scale=adc_fs_g * G0,
                          encoder_m=encoder_m)


def _done(written) -> None:
    """Say what was written (stdout), then its notes (stderr: stdout holds results only)."""
    from ._common import note

    typer.echo(written.report())
    for text in written.notes:
        note(text)


@app.command("random")
def random_cmd(
    ctx: typer.Context,
    out: Path = typer.Argument(..., help="Output HDF5 file."),
    params: str = _PARAMS,
    seed: int = _SEED,
    duration: float = typer.Option(60.0, "--duration", help="Record length, s."),
    fs: float = _FS,
    w_rms: float = typer.Option(1e-3, "--w-rms", help="RMS of road input w, m (0: F_d only)."),
    w_band: str = typer.Option("0.5:15", "--w-band", help="Band-pass of w, LO:HI Hz (6-pole Butterworth)."),
    fd_rms: float = typer.Option(0.0, "--fd-rms", help="RMS of disturbance force F_d, N."),
    fd_fc: float = typer.Option(2.0, "--fd-fc", help="Cut-off of the 4-pole low-pass on F_d, Hz."),
    oversample: int = typer.Option(10, "--oversample", help="Noise held over 1/(fs*oversample) s."),
    noise: float = _NOISE, noise_channels: str = _NOISE_CH, bias_a_s: float = _BIAS_S,
    bias_a_u: float = _BIAS_U, ft_ac_hz: float = _FT_AC, adc_bits: int = _ADC,
    adc_full_scale_g: float = _ADC_FS, encoder_m: float = _ENC, like: Path = _LIKE,
    lowpass: list[str] = _LOWPASS,
    derive: list[str] = _DERIVE, force: bool = _FORCE,
) -> None:
    """Random road input (and optional F_d), thesis sec. 4.4, simulated exactly from rest."""
    from .._io import check_output
    from ..simulate import RandomSettings, write_random
    from ..structure import load_model
    from ._common import command_line, note, parse_range

    lo, hi = parse_range(w_band, "--w-band")
    check_output(out, force=force)  # fail before simulating, not after
    chain, fs, ft_ac_hz, positions = _chain(like, lowpass, derive, fs, ft_ac_hz)
    p, structure = load_model(params)  # a file with "model": the extended car
    settings = RandomSettings(duration_s=duration, fs=fs, w_rms=w_rms, band_hz=(lo, hi),
                              fd_rms=fd_rms, fd_fc_hz=fd_fc, oversample=oversample, seed=seed)
    sensors = _sensors(noise, noise_channels, bias_a_s, bias_a_u, ft_ac_hz, adc_bits,
                       adc_full_scale_g, encoder_m)
    _done(write_random(out, p, settings, sensors, structure=structure, chain=chain,
                       positions=positions, force=force,
                       root_attrs={"command": command_line(ctx)}, on_note=note))


@app.command("sweep")
def sweep_cmd(
    ctx: typer.Context,
    out: Path = typer.Argument(..., help="Output HDF5 file (one group per dwell)."),
    params: str = _PARAMS,
    seed: int = _SEED,
    fs: float = _FS,
    freqs: str = typer.Option("3:19:1", "--freqs", help="Dwell frequencies: START:STOP:STEP (exact decimals, STOP included) or a comma list, Hz."),
    amplitude: float = typer.Option(2e-3, "--amplitude", help="Dwell amplitude of w, m."),
    settle: float = typer.Option(2.0, "--settle", help="Settling time discarded, s (whole cycles)."),
    dwell: float = typer.Option(3.0, "--dwell", help="Kept dwell length, s (whole cycles)."),
    noise: float = _NOISE, noise_channels: str = _NOISE_CH, bias_a_s: float = _BIAS_S,
    bias_a_u: float = _BIAS_U, ft_ac_hz: float = _FT_AC, adc_bits: int = _ADC,
    adc_full_scale_g: float = _ADC_FS, encoder_m: float = _ENC, like: Path = _LIKE,
    lowpass: list[str] = _LOWPASS,
    derive: list[str] = _DERIVE, force: bool = _FORCE,
) -> None:
    """Sine dwells (default +-2 mm, 3 to 19 Hz in 1 Hz steps), as in thesis sec. 5.4."""
    from .._io import check_output
    from ..simulate import write_sweep
    from ..structure import load_model
    from ._common import command_line, parse_freqs

    fl = parse_freqs(freqs, "--freqs")
    check_output(out, force=force)  # fail before simulating, not after
    chain, fs, ft_ac_hz, positions = _chain(like, lowpass, derive, fs, ft_ac_hz)
    p, structure = load_model(params)  # a file with "model": the extended car
    _done(write_sweep(out, p, freqs_hz=fl, amplitude_m=amplitude, fs=fs, settle_s=settle,
                      dwell_s=dwell, seed=seed,
                      sensors=_sensors(noise, noise_channels, bias_a_s, bias_a_u, ft_ac_hz,
                                       adc_bits, adc_full_scale_g, encoder_m),
                      structure=structure, chain=chain, positions=positions, force=force,
                      root_attrs={"command": command_line(ctx)}))


@app.command("road")
def road_cmd(
    ctx: typer.Context,
    out: Path = typer.Argument(..., help="Output HDF5 file."),
    params: str = _PARAMS,
    seed: int = _SEED,
    duration: float = typer.Option(60.0, "--duration", help="Record length, s."),
    fs: float = _FS,
    road_class: str = typer.Option("C", "--class", help="ISO 8608 road class A-H."),
    speed: float = typer.Option(20.0, "--speed", help="Vehicle speed, m/s."),
    oversample: int = typer.Option(10, "--oversample", help="Noise held over 1/(fs*oversample) s."),
    noise: float = _NOISE, noise_channels: str = _NOISE_CH, bias_a_s: float = _BIAS_S,
    bias_a_u: float = _BIAS_U, ft_ac_hz: float = _FT_AC, adc_bits: int = _ADC,
    adc_full_scale_g: float = _ADC_FS, encoder_m: float = _ENC, like: Path = _LIKE,
    lowpass: list[str] = _LOWPASS,
    derive: list[str] = _DERIVE, force: bool = _FORCE,
) -> None:
    """An ISO 8608 road profile of a class at a speed, simulated exactly from rest."""
    from .._io import check_output
    from ..simulate import write_road
    from ..structure import load_model
    from ._common import command_line, note

    check_output(out, force=force)  # fail before simulating, not after
    chain, fs, ft_ac_hz, positions = _chain(like, lowpass, derive, fs, ft_ac_hz)
    p, structure = load_model(params)  # a file with "model": the extended car
    _done(write_road(out, p, road_class=road_class, speed_m_s=speed, duration_s=duration,
                     fs=fs, oversample=oversample, seed=seed,
                     sensors=_sensors(noise, noise_channels, bias_a_s, bias_a_u, ft_ac_hz,
                                      adc_bits, adc_full_scale_g, encoder_m),
                     structure=structure, chain=chain, positions=positions, force=force,
                     root_attrs={"command": command_line(ctx)}, on_note=note))
