"""``qcar-id report``: :func:`build_report` runs the sections and writes the files."""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

from .._io import output_folder, write_text_atomic
from .._progress import Steps, step
from ..document import Document
from ..errors import OutputExistsError, UsageError
from ..params import QuarterCarParams, load_params
from ..records import Record, read_record
from .figures import compact_png
from .options import ReportOptions, ReportResult
from .sections.estimator import compute_estimator, compute_studies, render_estimator
from .sections.fit import compute_fit, render_fit
from .sections.frf import compute_frf, render_frf
from .sections.kalman import render_kalman
from .sections.montecarlo import compute_montecarlo, render_montecarlo
from .sections.record import compute_record, render_record
from .sections.reproduce import render_reproduce

__all__ = ["build_report"]


def _true_params(rec: Record) -> QuarterCarParams | None:
    """Truth of a synthetic record: its ``params`` attribute or a ``.truth.json`` beside it."""
    raw = rec.attrs.get("params")
    if raw:
        try:
            return load_params(json.loads(raw))
        except (ValueError, TypeError):
            return None
    if rec.source:
        truth = Path(rec.source).with_suffix("").with_suffix(".truth.json")
        if truth.exists():
            data = json.loads(truth.read_text())
            return load_params(data.get("true_params", data))
    return None


def _check_out(opts: ReportOptions) -> Path:
    from .._io import check_output_folder

    out = Path(opts.out)
    check_output_folder(out, option="--out")  # a read-only place fails before the sections
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: report output must be a folder")
    if not opts.force:
        for name in ("report.md", "report.html"):
            if (out / name).exists():
                raise OutputExistsError(f"{out / name}: a report exists; pass --force to replace it")
    return out


def section_names(opts: ReportOptions) -> list[str]:
    """The steps :func:`build_report` runs with ``opts``, in order (its progress counts them)."""
    names = ["record"]
    if not opts.params:
        names.append("identification")
    if opts.sweep:
        names.append("frequency response")
    if _studies(opts):
        names.append("simulation studies")
    names += ["estimator", "kalman"]
    if opts.mc_seeds > 0:
        names.append("monte carlo")
    return names + ["files"]


def _shipped(opts: ReportOptions) -> bool:
    """Whether the record is the shipped dataset (the default ``data``), not the user's own."""
    return Path(opts.data) == ReportOptions.data


def _studies(opts: ReportOptions) -> bool:
    """Whether the thesis's simulation studies run (default: with the shipped record only)."""
    return _shipped(opts) if opts.studies is None else bool(opts.studies)


def _sections(doc: Document, rec: Record, opts: ReportOptions, scratch: Path,
              progress: Steps | None = None) -> tuple[dict, list[Path]]:
    """Compute and render every section into ``doc``: the numbers by section, the figures."""
    figs: list[Path] = []
    truth = _true_params(rec)
    p_ref = load_params(opts.params) if opts.params else (truth or QuarterCarParams.preset("thesis"))
    numbers = {"options": opts.to_dict()}
    with step(progress, "record"):
        sec = compute_record(rec, p_ref)
        figs += render_record(doc, sec, scratch)
        numbers["record"] = sec.to_dict()
    if opts.params:
        p_model, p_label = p_ref, "given"
    else:
        with step(progress, "identification"):
            fit = compute_fit(rec, truth, opts.initial)
            figs += render_fit(doc, fit, scratch)
            numbers["fit"], p_model, p_label = fit.to_dict(), fit.params, "fitted"
    if opts.sweep:
        with step(progress, "frequency response"):
            frf = compute_frf(Path(opts.sweep), p_model, p_label)
            figs += render_frf(doc, frf, scratch)
            numbers["frf"] = frf.to_dict()
    duration_s = 20.0 if opts.quick else opts.study_duration_s
    studies = None
    if _studies(opts):
        with step(progress, "simulation studies"):
            studies = compute_studies(seed=opts.seed, duration_s=duration_s)
    with step(progress, "estimator"):
        est = compute_estimator(rec, p_model, p_label, seed=opts.seed, duration_s=duration_s,
                                studies=studies, yours=not _shipped(opts))
        figs += render_estimator(doc, est, scratch)
        numbers["estimator"] = est.to_dict()
    with step(progress, "kalman"):
        numbers["kalman"], kfigs = render_kalman(doc, rec, p_model, p_label, scratch)
        figs += kfigs
    if opts.mc_seeds > 0:
        with step(progress, "monte carlo"):
            mc = compute_montecarlo(p_model, p_label,
                                    seeds=min(opts.mc_seeds, 6) if opts.quick else opts.mc_seeds,
                                    duration_s=10.0 if opts.quick else 60.0,
                                    excitation_seed=opts.seed, scratch=scratch)
            figs += render_montecarlo(doc, mc, scratch)
            numbers["montecarlo"] = mc.to_dict()
    render_reproduce(doc, opts)
    _number_sections(doc)
    return numbers, figs


def _number_sections(doc: Document) -> None:
    """Number the sections 1, 2, 3 ... in the order they were rendered (each section writes
    its number of the full report: without the sweep, "4." would follow "2."), and their
    subsections ``N.k`` with them."""
    import re

    n, new = 0, None
    for i, b in enumerate(doc.blocks):
        if b[0] != "h":
            continue
        m = re.match(r"(\d+)\.(\d+)?\s", b[2])
        if m is None:
            continue
        if b[1] == 2 and m.group(2) is None:
            n += 1
            new = n
            doc.blocks[i] = ("h", b[1], f"{n}. {b[2][m.end():]}")
        elif m.group(2) is not None and new is not None:
            doc.blocks[i] = ("h", b[1], f"{new}.{m.group(2)} {b[2][m.end():]}")


def resolve_inputs(opts: ReportOptions) -> tuple[ReportOptions, list[str]]:
    """``opts`` with its default datasets checked: the notes to show, or a one-line error.

    The defaults ``datasets/rig_random.h5`` and ``datasets/sweep.h5`` are relative to the
    current folder (a checkout of qcar-id); elsewhere a missing default record is a
    :class:`~qcar_id.errors.UsageError` that says to pass ``--data``, and a missing default
    sweep leaves the frequency-response section out with a note.
    """
    import dataclasses

    notes: list[str] = []
    if _shipped(opts) and not Path(opts.data).is_file():
        raise UsageError(f"the default record {opts.data} is not in the current folder (it is "
                         "part of a qcar-id checkout, not of the installed package); pass --data "
                         "FILE")
    if opts.sweep is not None and Path(opts.sweep) == ReportOptions.sweep and not Path(opts.sweep).is_file():
        notes.append(f"the default sweep {opts.sweep} is not in the current folder: the "
                     "frequency-response section is left out (pass --sweep FILE, or --no-sweep)")
        opts = dataclasses.replace(opts, sweep=None)
    return opts, notes


def build_report(opts: ReportOptions = ReportOptions(), *,
                 progress: Steps | bool | None = None, on_note=None) -> ReportResult:
    """Run the pipeline and write the report.

    Parameters
    ----------
    opts : ReportOptions
    progress : Steps or bool, optional
        Told of each finished section (:func:`section_names`); ``True``: a
        :class:`~qcar_id._progress.Steps` display named ``report`` on stderr (a bar on a
        terminal, a line per section otherwise); None or False: silent.
    on_note : callable, optional
        Called with each note on the inputs (a default sweep that is not there) once they
        are checked, before any work; the notes are also in the result.

    Returns
    -------
    ReportResult

    Notes
    -----
    Nothing is left behind by a build that fails or is interrupted: the figures are drawn
    in a scratch folder inside ``out`` and moved in at the end (a previous report stays
    untouched until then), and an ``out`` folder the build created is removed again.
    """
    t0 = time.perf_counter()
    opts, notes = resolve_inputs(opts)  # a missing default dataset: one line, before any work
    for text in notes if on_note is not None else ():
        on_note(text)
    if progress is True:
        with Steps("report", len(section_names(opts))) as steps:
            return _check_and_build(opts, t0, notes, steps)
    return _check_and_build(opts, t0, notes, progress or None)


def _check_and_build(opts: ReportOptions, t0: float, notes: list[str],
                     progress: Steps | None) -> ReportResult:
    """:func:`build_report` once its inputs are resolved: the checks, then the build."""
    rec = read_record(opts.data, opts.group)
    rec.require("a_s", "a_u", "w", purpose="the report")
    if opts.sweep:  # every input checked before the first section (each dwell a sine)
        from ..frf import sweep_frf
        from ..records import read_records

        sweep_frf(read_records(opts.sweep))
    out = _check_out(opts)
    with output_folder(out):  # a folder the build creates is removed again if it fails
        return _build(opts, rec, out, t0, notes, progress)


def _build(opts: ReportOptions, rec: Record, out: Path, t0: float, notes: list[str],
           progress: Steps | None) -> ReportResult:
    """The sections and the files of :func:`build_report`, in the folder ``out``."""
    scratch = Path(tempfile.mkdtemp(prefix=".report.", dir=out))
    try:
        if _shipped(opts):
            doc = Document("qcar-id report: the thesis's study on a synthetic rig record")
        else:
            doc = Document(f"qcar-id report: your record {Path(opts.data).name}"
                           + (f" ({opts.group})" if opts.group else ""))
        doc.para("Generated by `qcar-id report`; every number below is computed from the data. "
                 "Values quoted from the thesis are labelled as such.")
        numbers, figs = _sections(doc, rec, opts, scratch, progress)
        with step(progress, "files"):
            final_figs = []
            for f in figs:
                dest = out / f.name
                compact_png(f).replace(dest)
                final_figs.append(dest)
            doc.blocks = [(b[0], out / b[1].name, b[2]) if b[0] == "fig" else b for b in doc.blocks]
            md = write_text_atomic(out / "report.md", doc.to_markdown(relative_to=out))
            ht = write_text_atomic(out / "report.html", doc.to_html())
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return ReportResult(out, md, ht, final_figs, numbers, time.perf_counter() - t0, notes)
