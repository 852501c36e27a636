"""The batch engine on real (cheap) jobs: summary and score.

One LocalCluster of two processes is shared by the module (start-up costs
seconds); the test whose job kills its worker has a cluster of its own; one test
runs the CLI's own LocalCluster, one a separately started ``dask scheduler``
with two ``dask worker`` processes, one kills a running batch with SIGKILL,
Ctrl-Cs its resumed run and resumes it again.  Everything listens on 127.0.0.1
only.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from qcar_id.batch import (
    JobOutput,
    JobSpec,
    expand_inputs,
    plan_jobs,
    run_batch,
    run_job,
)
from qcar_id.cli import app
from qcar_id.errors import InputError, OutputExistsError
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, read_record, write_records
from qcar_id.simulate import RandomSettings, random_record

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "datasets" / "reference"
LOOPBACK = "127.0.0.1"
# columns that depend on where and when a job ran, not on what it computed
VOLATILE = ["wall_s", "cpu_s", "worker"]


# the module-scoped `cluster` fixture is in conftest.py


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    """Three good 4 s records, a two-dwell file, and three bad files."""
    d = tmp_path_factory.mktemp("recs")
    p = QuarterCarParams.preset("thesis")
    for i in range(3):
        write_records(d / f"good{i}.h5", random_record(p, RandomSettings(duration_s=4, seed=i)))
    two = [Record(r.channels, r.sample_rate_hz, name=n)
           for r, n in ((random_record(p, RandomSettings(duration_s=2, seed=7)), "run_a"),
                        (random_record(p, RandomSettings(duration_s=3, seed=8)), "run_b"))]
    write_records(d / "two.h5", two)
    # truncated: the first 40 % of a good file's bytes
    data = (d / "good0.h5").read_bytes()
    (d / "truncated.h5").write_bytes(data[: int(0.4 * len(data))])
    (d / "notes.h5").write_text("this is not HDF5\n")
    # a valid record without the road input w (score needs it; summary does not)
    r = random_record(p, RandomSettings(duration_s=2, seed=9))
    write_records(d / "no_w.h5", Record({k: v for k, v in r.channels.items() if k != "w"},
                                        r.sample_rate_hz))
    return d


def _table(path: Path) -> pd.DataFrame:
    df = pd.read_parquet(path)
    return df.drop(columns=VOLATILE).sort_values(["file", "group"]).reset_index(drop=True)


# --- planning, no cluster ---------------------------------------------------------

def test_expand_inputs_folders_globs_duplicates(recs):
    files = expand_inputs([str(recs), str(recs / "good*.h5"), str(recs / "two.h5")])
    names = [f.name for f in files]
    assert sorted(names) == sorted(["good0.h5", "good1.h5", "good2.h5", "two.h5", "truncated.h5",
                                    "notes.h5", "no_w.h5"])
    assert len(names) == len(set(names))
    # a missing input is exit 3 in a batch as in `qcar-id fit` (issue 24 item 11)
    with pytest.raises(InputError, match="no such file"):
        expand_inputs([str(recs / "missing.h5")])
    with pytest.raises(InputError, match="matches no file"):
        expand_inputs([str(recs / "zz*.h5")])


def test_keys_follow_content_group_and_options(recs, tmp_path):
    copy = tmp_path / "copy_of_good0.h5"
    copy.write_bytes((recs / "good0.h5").read_bytes())
    a, b, c = plan_jobs([recs / "good0.h5", copy, recs / "good1.h5"], "summary", {})
    assert a.key == b.key  # same bytes: the same job wherever the file lives
    assert a.key != c.key
    (a2,) = plan_jobs([recs / "good0.h5"], "summary", {"x": 1})
    assert a2.key != a.key and a2.options_hash != a.options_hash
    two = plan_jobs([recs / "two.h5"], "summary", {})
    assert [s.group for s in two] == ["run_a", "run_b"] and two[0].key != two[1].key
    # a truncated file cannot be listed: one job anyway, which fails on the worker
    (t,) = plan_jobs([recs / "truncated.h5"], "summary", {})
    assert t.group is None and t.sha256 is not None


def test_run_job_detects_a_file_changed_after_planning(recs, tmp_path):
    f = tmp_path / "changing.h5"
    f.write_bytes((recs / "good1.h5").read_bytes())
    (spec,) = plan_jobs([f], "summary", {})
    assert run_job(spec)["status"] == "ok"
    f.write_bytes((recs / "good2.h5").read_bytes())
    it = run_job(spec)
    assert it["status"] == "input-error" and "changed since the batch was planned" in it["message"]
    assert run_job(JobSpec("no-such-kind", str(f)))["status"] == "input-error"
    # the client saw the file but the worker does not (no shared file system): redone on resume
    gone = run_job(JobSpec("summary", str(tmp_path / "gone.h5"), sha256=spec.sha256))
    assert gone["status"] == "error" and "no such file on worker" in gone["message"]


# --- a worker that dies, on a cluster of its own -------------------------------------

@pytest.fixture
def own_cluster(compile_cache):
    """Address of a new two-worker LocalCluster made as `run_batch` makes its own
    (``distributed.scheduler.allowed-failures`` 1, one thread per worker, loopback), so
    the workers this test kills do not touch the shared cluster, whatever the order."""
    from qcar_id.batch.engine import _cluster

    client, c = _cluster(2, None)
    try:
        yield c.scheduler_address
    finally:
        client.close()
        c.close()


def _die_job(record, options):
    """A job that kills its worker process on the record named 'die'."""
    if record.name == "die":
        os._exit(17)
    return JobOutput(row={"samples": record.n})


@pytest.mark.slow
def test_a_dying_worker_becomes_a_row(own_cluster, recs, tmp_path):
    r = read_record(recs / "good0.h5")
    f = tmp_path / "die.h5"
    write_records(f, [Record(r.channels, r.sample_rate_hz, name=n)
                       for n in ("ok1", "die", "ok2", "ok3", "ok4")])
    res = run_batch(plan_jobs([f], f"{__name__}:_die_job", {}), tmp_path / "out",
                    table="t", scheduler=own_cluster)
    by = {it["group"]: it for it in res.items}
    assert [by[f"ok{i}"]["status"] for i in range(1, 5)] == ["ok"] * 4
    assert by["ok1"]["row"]["samples"] == 4000
    assert by["die"]["status"] == "worker-died" and "worker died" in by["die"]["message"]


# --- on the shared cluster ----------------------------------------------------------

def test_mixed_batch_one_row_per_record(cluster, recs, tmp_path):
    out = tmp_path / "out"
    specs = plan_jobs(expand_inputs([str(recs)]), "summary", {})
    res = run_batch(specs, out, table="summary", scheduler=cluster)
    df = res.to_pandas().set_index("file")
    assert len(df) == 8 == len(specs)  # two.h5 gives two rows
    status = {Path(it["file"]).name + (f":{it['group']}" if it["group"] not in ("/", None) else ""):
              it["status"] for it in res.items}
    assert status == {"good0.h5": "ok", "good1.h5": "ok", "good2.h5": "ok",
                      "two.h5:run_a": "ok", "two.h5:run_b": "ok", "no_w.h5": "ok",
                      "truncated.h5": "input-error", "notes.h5": "input-error"}
    msg = dict(zip(df.index.map(lambda f: Path(f).name), df["message"], strict=True))
    assert "truncated.h5" in msg["truncated.h5"] and "truncated" in msg["truncated.h5"]
    assert "not an HDF5 file" in msg["notes.h5"]
    assert not res.ok and res.n_failed == 2
    # numbers against an independent read of the file (h5py + numpy)
    with h5py.File(recs / "good1.h5") as f:
        a_u = f["a_u"][()]
    row = df.loc[str(recs / "good1.h5")]
    assert row["samples"] == 4000 and row["duration_s"] == pytest.approx(4.0)
    assert row["rms_a_u"] == pytest.approx(np.sqrt(np.mean(a_u**2)), rel=1e-12)
    # the table on disk (both formats) and one item JSON per job
    pq = _table(out / "summary.parquet")
    csv = pd.read_csv(out / "summary.csv")
    csv.columns = csv.columns.str.replace(r" \[.*\]$", "", regex=True)  # docs/formats.md
    csv = csv.drop(columns=VOLATILE)
    assert len(pq) == len(csv) == 8
    assert sorted(pq["key"]) == sorted(csv["key"])
    items = sorted((out / "items").glob("*.json"))
    assert len(items) == 8
    doc = json.loads((out / "items" / f"{specs[0].key}.json").read_text())
    assert doc["schema"] == "qcar-id.batch-item/1" and doc["sha256"] == specs[0].sha256
    man = json.loads((out / "batch.json").read_text())
    assert man["counts"] == {"ok": 6, "input-error": 2} and man["interrupted"] is False
    # an existing batch is not overwritten by accident
    with pytest.raises(OutputExistsError):
        run_batch(specs, out, table="summary", scheduler=cluster)
    run = CliRunner()
    r = run.invoke(app, ["batch", "info", str(recs / "good*.h5"), "-o", str(out), "--scheduler",
                         cluster])
    assert r.exit_code == 2 and "--resume" in r.output
    r = run.invoke(app, ["batch", "info", str(recs / "good*.h5"), "-o", str(tmp_path / "g"),
                         "--scheduler", cluster])
    assert r.exit_code == 0, r.output
    assert "3 job(s): 3 ok" in r.output and (tmp_path / "g" / "summary.csv").exists()


@pytest.mark.slow
def test_batch_csv_names_each_column_with_its_unit(cluster, recs, tmp_path):
    """The CSV tables say each column's unit (issue 13); the Parquet tables keep bare names."""
    files = [recs / "good0.h5", recs / "good1.h5"]
    run_batch(plan_jobs(files, "summary", {}), tmp_path / "i", table="summary", scheduler=cluster)
    df = pd.read_csv(tmp_path / "i" / "summary.csv").set_index("file")
    # what the quantities are measured in, written out here, not taken from the code
    for col in ("wall_s [s]", "cpu_s [s]", "duration_s [s]", "sample_rate_hz [Hz]",
                "rms_a_s [m/s^2]", "rms_a_u [m/s^2]", "rms_w [m]", "rms_w_dot [m/s]",
                "rms_F_t [N]", "status", "sha256", "samples", "channels"):
        assert col in df.columns, (col, list(df.columns))
    with h5py.File(recs / "good1.h5") as f:
        a_s, fs = f["a_s"][()], float(f.attrs["sample_rate_hz"])
        assert f["a_s"].attrs["units"] in ("m/s^2", b"m/s^2")
    row = df.loc[str(recs / "good1.h5")]
    assert row["rms_a_s [m/s^2]"] == pytest.approx(np.sqrt(np.mean(a_s**2)), rel=1e-12)
    assert row["duration_s [s]"] == pytest.approx(a_s.size / fs)
    assert row["sample_rate_hz [Hz]"] == pytest.approx(fs)
    pq = pd.read_parquet(tmp_path / "i" / "summary.parquet")
    assert "rms_a_s" in pq.columns and not any("[" in c for c in pq.columns)
    bare = df.reset_index().rename(columns=lambda c: c.split(" [")[0])
    assert list(bare.columns) == list(pq.columns)

    opts = {"params": QuarterCarParams.preset("thesis").to_dict(), "channels": ["a_s", "F_t"]}
    run_batch(plan_jobs(files, "score", opts), tmp_path / "s", table="scores", scheduler=cluster)
    sc = pd.read_csv(tmp_path / "s" / "scores.csv")
    for col in ("a_s_db [dB]", "a_s_percent [%]", "a_s_fit_percent [%]", "F_t_db [dB]",
                "method"):
        assert col in sc.columns, (col, list(sc.columns))
    pq = pd.read_parquet(tmp_path / "s" / "scores.parquet")
    np.testing.assert_allclose(sc["a_s_percent [%]"], pq["a_s_percent"], rtol=1e-12)


@pytest.mark.slow
def test_resume_redoes_only_what_is_missing(cluster, recs, tmp_path):
    out = tmp_path / "out"
    files = [recs / "good0.h5", recs / "good1.h5", recs / "no_w.h5"]
    opts = {"params": QuarterCarParams.preset("thesis").to_dict()}
    first = run_batch(plan_jobs(files, "score", opts), out, table="scores", scheduler=cluster)
    assert first.counts == {"ok": 2, "input-error": 1}
    assert "no_w.h5" in first.items[2]["message"] and "w" in first.items[2]["message"]
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "items").glob("*.json")}
    # one file more: only it runs; the failed one keeps its (deterministic) row
    again = run_batch(plan_jobs([*files, recs / "good2.h5"], "score", opts), out, table="scores",
                      scheduler=cluster, resume=True)
    assert again.ran == 1 and again.resumed == 3 and again.counts == {"ok": 3, "input-error": 1}
    for p in (out / "items").glob("*.json"):
        if p.name in stamps:
            assert p.stat().st_mtime_ns == stamps[p.name]
    # an item another qcar-id version made is redone
    old = next((out / "items").glob("*.json"))
    doc = json.loads(old.read_text())
    old.write_text(json.dumps({**doc, "qcar_id_version": "0.0.0"}))
    redo = run_batch(plan_jobs([*files, recs / "good2.h5"], "score", opts), out, table="scores",
                     scheduler=cluster, resume=True)
    assert redo.ran == 1 and redo.resumed == 3
    assert json.loads(old.read_text())["qcar_id_version"] != "0.0.0"
    # other options are other jobs
    other = run_batch(plan_jobs(files, "score", {**opts, "method": "tustin"}), out,
                      table="scores", scheduler=cluster, resume=True)
    assert other.ran == 3 and other.resumed == 0
    assert set(other.to_pandas()["method"].dropna()) == {"tustin"}


def test_score_on_independent_reference(cluster, tmp_path):
    """The true car explains the independent simulator's record; a wrong car does not."""
    f = REF / "thesis_random_clean.h5"
    truth = json.loads((REF / "thesis_random_clean.truth.json").read_text())["true_params"]
    wrong = QuarterCarParams.preset("thesis-initial").to_dict()
    specs = [*plan_jobs([f], "score", {"params": truth}),
             *plan_jobs([f], "score", {"params": wrong})]
    res = run_batch(specs, tmp_path / "out", table="scores", scheduler=cluster)
    good, bad = res.items
    assert good["status"] == bad["status"] == "ok"
    # README: the hermite model reproduces this record to about 1e-5 relative RMS
    assert good["row"]["a_s_percent"] < 0.01 and good["row"]["a_u_percent"] < 0.01
    assert bad["row"]["a_s_percent"] > 1.0


# --- interruptions, synchronised by a gate ------------------------------------------

def _gated_score_job(record, options):
    """``score`` behind a gate: once ``GATE/limit`` jobs have passed, a job waits for more.

    ``options["gate"]`` is a folder; each job that passes leaves ``passed-<group>-<ns>`` in
    it when done (jobs run one at a time on a one-thread worker, so exactly ``limit`` pass
    before the next one waits); ``GATE/open`` lets every job through.  A waiting job gives
    up (an ``error`` row no one reads) once ``options["manifest"]`` (the batch's
    ``batch.json``) says the batch was interrupted: the client writes it before it closes
    its cluster, whose workers wait for their running job; and after 120 s in any case.
    """
    from qcar_id.batch.jobs import score_job

    gate, manifest = Path(options["gate"]), Path(options["manifest"])

    def interrupted():
        try:
            return json.loads(manifest.read_text())["interrupted"] is True
        except (OSError, ValueError, KeyError):
            return False

    t_end = time.monotonic() + 120
    while (not (gate / "open").exists()
           and len(list(gate.glob("passed-*"))) >= int((gate / "limit").read_text())):
        if interrupted() or time.monotonic() > t_end:
            raise RuntimeError(f"{gate}: the gate was not opened")
        time.sleep(0.01)
    out = score_job(record, {k: v for k, v in options.items() if k not in ("gate", "manifest")})
    (gate / f"passed-{record.name}-{time.monotonic_ns()}").touch()
    return out


GATED = f"{__name__}:_gated_score_job"

# `qcar-id batch score` whose jobs are the gated kind: the CLI's own code path (options,
# run_batch, the root group's Ctrl-C handling and exit codes), only the kind swapped.  Ctrl-C
# as in a terminal: a runner started in the background (no job control) ignores SIGINT, and
# its children would inherit that
_GATED_CLI = """\
import signal
import sys

signal.signal(signal.SIGINT, signal.default_int_handler)
import qcar_id.batch.engine
from qcar_id.cli import main

kind, gate, manifest = sys.argv[1:4]
del sys.argv[1:4]
# run_records (what the command calls) plans through the engine's plan_jobs
plan = qcar_id.batch.engine.plan_jobs
qcar_id.batch.engine.plan_jobs = lambda files, _kind, options, **kw: plan(
    files, kind, {**options, "gate": gate, "manifest": manifest}, **kw)
main()
"""


def _wait_for(what, cond, proc, timeout_s=120):
    """Wait until ``cond()``; fail with ``what`` if the process ends first or time runs out."""
    t_end = time.monotonic() + timeout_s
    while not cond():
        if proc.poll() is not None:
            pytest.fail(f"the batch ended (exit {proc.returncode}) before {what}")
        if time.monotonic() > t_end:
            pytest.fail(f"not within {timeout_s} s: {what}")
        time.sleep(0.02)


@pytest.mark.slow
def test_cli_resume_after_sigkill_and_ctrl_c(cluster, tmp_path, monkeypatch):
    """SIGKILL a running `qcar-id batch score` mid-way, then Ctrl-C a resumed run; a last
    --resume finishes without redoing anything done.

    The jobs pass a gate (:func:`_gated_score_job`): the first run is let through for k
    jobs, the second for k more, so each signal lands while a job is running and the rest
    are queued, however loaded the machine is.
    """
    r = read_record(ROOT / "datasets" / "clean_random.h5").slice(0, 10000)
    f = tmp_path / "campaign.h5"
    n, k = 8, 2
    write_records(f, [Record(r.channels, r.sample_rate_hz, name=f"run{i:02d}") for i in range(n)])
    gate = tmp_path / "gate"
    gate.mkdir()
    out = tmp_path / "out"
    items, manifest = out / "items", out / "batch.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(Path(__file__).parent)])}

    def start(*extra):
        return subprocess.Popen([sys.executable, "-c", _GATED_CLI, GATED, str(gate), str(manifest),
                                 "batch", "score", str(f), "-o", str(out), "--workers", "1",
                                 "-q", *extra],
                                cwd=ROOT, env=env, start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def n_items():
        return len(list(items.glob("*.json")))

    def waiting():  # the limit is reached: the next job waits at the gate
        return len(list(gate.glob("passed-*"))) >= int((gate / "limit").read_text())

    (gate / "limit").write_text(str(k))
    proc = start()
    try:
        _wait_for(f"{k} items were written", lambda: waiting() and n_items() == k, proc)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client, its nanny and worker
        proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in items.glob("*.json")}
    assert len(before) == k
    for p in before:
        assert json.loads((items / p).read_text())["status"] == "ok"  # atomic: no torn item
    # Ctrl-C (SIGINT to the process group) during a resumed run: the table is written with
    # the rest marked pending, exit 130
    (gate / "limit").write_text(str(2 * k))
    proc = start("--resume")
    try:
        _wait_for(f"{2 * k} items were written", lambda: waiting() and n_items() == 2 * k, proc)
        os.killpg(proc.pid, signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("the batch did not end within 60 s of Ctrl-C")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    # the CLI's one line, and nothing else: the workers got the SIGINT too and ignore it
    assert err.strip().splitlines() == ["qcar-id: interrupted"], err
    man = json.loads(manifest.read_text())
    done = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in items.glob("*.json")}
    assert man["interrupted"] is True and len(done) == 2 * k and set(before) < set(done), man
    assert man["counts"] == {"ok": 2 * k, "pending": n - 2 * k}, man
    df = pd.read_parquet(out / "scores.parquet")
    assert len(df) == n and (df["status"] == "pending").sum() == n - 2 * k
    # the last --resume (on the shared cluster, the gate open) runs only the rest
    (gate / "open").touch()
    import qcar_id.batch.engine

    plan = qcar_id.batch.engine.plan_jobs
    monkeypatch.setattr("qcar_id.batch.engine.plan_jobs", lambda files, _kind, options, **kw: plan(
        files, GATED, {**options, "gate": str(gate), "manifest": str(manifest)}, **kw))
    res = CliRunner().invoke(app, ["batch", "score", str(f), "-o", str(out), "--resume",
                                   "--scheduler", cluster, "--json", "-q"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["counts"] == {"ok": n} and doc["resumed"] == 2 * k and doc["ran"] == n - 2 * k
    for name, (mtime, data) in done.items():
        assert (items / name).stat().st_mtime_ns == mtime and (items / name).read_bytes() == data
    df = pd.read_parquet(out / "scores.parquet")
    assert len(df) == n and set(df["status"]) == {"ok"} and df["group"].is_unique
    # every record ran exactly once over the three runs
    passed = sorted(p.name.rsplit("-", 1)[0] for p in gate.glob("passed-*"))
    assert passed == [f"passed-run{i:02d}" for i in range(n)]


def _start(args, env, log):
    return subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _scheduler_address(path: Path, proc, log: Path, timeout_s: float = 60) -> str:
    """The address in a ``dask scheduler --scheduler-file``, once the file is complete.

    The scheduler writes the file in place (not atomically), so a read can find it
    missing, empty or cut short: retried until it parses, the scheduler exits or time
    runs out (then the failure says which, with the log).
    """
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            return json.loads(path.read_text())["address"]
        except (OSError, ValueError, KeyError) as exc:
            why = f"{type(exc).__name__}: {exc}"
        if proc.poll() is not None:
            pytest.fail(f"dask scheduler exited ({proc.returncode}) before writing {path} "
                        f"({why}); log:\n{log.read_text()}")
        if time.monotonic() > t_end:
            pytest.fail(f"dask scheduler: no complete {path} within {timeout_s:g} s ({why}); "
                        f"log:\n{log.read_text()}")
        time.sleep(0.05)


@pytest.mark.slow
def test_external_scheduler_gives_the_local_table(recs, tmp_path):
    """`dask scheduler` + two `dask worker` processes on loopback: `batch fit` gives the
    table of a local run (timings aside)."""
    from distributed import Client

    dask_cli = Path(sys.executable).with_name("dask")
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = []
    with open(tmp_path / "dask.log", "w") as log:
        try:
            procs.append(_start([str(dask_cli), "scheduler", "--host", LOOPBACK, "--port", "0",
                                 "--no-dashboard", "--dashboard-address", f"{LOOPBACK}:0",
                                 "--scheduler-file", str(sched_file)], env, log))
            for _ in range(2):
                procs.append(_start([str(dask_cli), "worker", "--scheduler-file",
                                     str(sched_file), "--host", LOOPBACK, "--nthreads", "1",
                                     "--no-dashboard", "--dashboard-address", f"{LOOPBACK}:0"], env, log))
            address = _scheduler_address(sched_file, procs[0], tmp_path / "dask.log")
            assert address.startswith(f"tcp://{LOOPBACK}:")
            with Client(address, timeout="30s") as c:
                c.wait_for_workers(2, timeout=60)
                assert len(c.scheduler_info()["workers"]) == 2
            files = [str(recs / "good0.h5"), str(recs / "two.h5"), str(recs / "truncated.h5"),
                     str(recs / "no_w.h5")]
            run = CliRunner()
            fit = ["batch", "fit", *files, "--initial", "thesis"]
            remote = run.invoke(app, [*fit, "-o", str(tmp_path / "remote"), "--scheduler",
                                      address, "-q"])
            local = run.invoke(app, [*fit, "-o", str(tmp_path / "local"), "--workers", "2"])
        finally:
            for p in procs[::-1]:
                os.killpg(p.pid, signal.SIGTERM)
            for p in procs:
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
    assert remote.exit_code == local.exit_code == 5, (remote.output, local.output)
    assert "completed" in local.stderr  # the progress line
    a = _table(tmp_path / "remote" / "fits.parquet").drop(columns=["solve_s"])
    b = _table(tmp_path / "local" / "fits.parquet").drop(columns=["solve_s"])
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-9)
    # sorted by file: good0, no_w (the fit needs w), truncated, two.h5's two records
    assert list(a["status"]) == ["ok", "input-error", "input-error", "ok", "ok"]
    assert a["k_s"].notna().sum() == 3 and a["success"].sum() == 3
