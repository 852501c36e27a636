"""The structure search (``qcar-id fit --model auto``): its refusals, and on three synthetic
encoder rigs made by an independent simulator (tests/_rigs.py: solve_ivp of the car written
out) it finds the hidden extensions, its held-out error is within 1.1x of the true model's
through the same chain, and the linear fit is visibly worse."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.errors import UsageError
from qcar_id.fit.search import LIBRARY, parse_auto

sys.path.insert(0, str(Path(__file__).parent))


def _one_error_line(res, code):
    assert res.exit_code == code, res.output
    lines = [ln for ln in res.stderr.strip().splitlines()
             if not ln.startswith(("note: ", "warning: ", "step "))]
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error: "), res.stderr
    return lines[0]


def test_parse_auto():
    assert parse_auto("auto") == LIBRARY
    assert parse_auto("auto:inerter,friction=unsprung,stribeck=unsprung") == (
        "inerter=on", "friction=unsprung", "stribeck=unsprung")
    with pytest.raises(UsageError, match="did you mean 'friction'"):
        parse_auto("auto:frictoin=sprung")
    with pytest.raises(UsageError, match="no extension"):
        parse_auto("auto:")


@pytest.fixture(scope="module")
def small_records(tmp_path_factory):
    """A training and two held-out records (the package's simulator: inputs only matter here)."""
    from qcar_id.extended import simulate_extended
    from qcar_id.params import QuarterCarParams
    from qcar_id.records import Record, write_records
    from qcar_id.structure import ModelStructure

    tmp = tmp_path_factory.mktemp("search")
    fs, n = 200.0, 400
    t = np.arange(n) / fs
    w = 1e-3 * np.sin(2 * np.pi * 2 * t)
    wd = 1e-3 * 2 * np.pi * 2 * np.cos(2 * np.pi * 2 * t)
    Fc = 50 * np.sin(2 * np.pi * 3 * t)
    p = QuarterCarParams.preset("thesis")
    out = simulate_extended(p, ModelStructure(), fs=fs, w=w, w_dot=wd, F_c=Fc)
    ch = {"w": w, "w_dot": wd, "a_s": out["a_s"], "a_u": out["a_u"], "F_c": Fc}
    paths = {}
    for name, chans in (("train", ch), ("held", ch),
                        ("held_nofc", {k: v for k, v in ch.items() if k != "F_c"})):
        paths[name] = write_records(tmp / f"{name}.h5", Record(dict(chans), fs))
    return paths


def test_auto_refusals(small_records, tmp_path):
    r = CliRunner()
    tr, held, nofc = (str(small_records[k]) for k in ("train", "held", "held_nofc"))
    line = _one_error_line(r.invoke(app, ["fit", tr, "--model", "auto"]), 2)
    assert "--validate" in line
    line = _one_error_line(r.invoke(app, ["fit", tr, "--model", "auto:inerter,frictoin=sprung",
                                          "--validate", held]), 2)
    assert "frictoin" in line
    out = tmp_path / "best.json"
    line = _one_error_line(r.invoke(app, ["fit", tr, "--model", "auto:inerter", "--validate", nofc,
                                          "--out", str(out)]), 3)
    assert "held_nofc" in line and "F_c" in line
    assert not out.exists() and not (tmp_path / "best.search.png").exists()


# --- three rigs, each hiding a different structure -------------------------------------------

CANDIDATES = "auto:friction=sprung,friction=unsprung,friction=suspension,actuator=lag,inerter"
RIGS = {
    "lag": (("actuator=lag",), {"tau_act": 0.008, "g_act": 1.0}),
    "friction2": (("friction=unsprung", "friction=suspension"),
                  {"Ff_u": 0.012 * 2785.0886, "Ff_su": 0.008 * 2785.0886, "v_eps": 1e-3}),
    "inerter": (("inerter=on",), {"b_in": 12.0}),
}


@pytest.mark.slow
@pytest.mark.parametrize("rig", list(RIGS))
def test_search_finds_the_hidden_structure(rig, tmp_path):
    import _rigs

    from qcar_id.fit.compare import compare_fits

    exts, truth = RIGS[rig]
    train = [_rigs.import_run(tmp_path, f"run{s}", truth, s, 8.0)[0] for s in (1, 2)]
    held_path, held = _rigs.import_run(tmp_path, "held", truth, 7, 8.0)
    out = tmp_path / "best.json"
    res = CliRunner().invoke(app, ["fit", *map(str, train), "--model", CANDIDATES, "--validate",
                                   str(held_path), "--wide", "--out", str(out), "--workers", "2"])
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert (tmp_path / "best.search.png").stat().st_size > 1000
    found = set(doc["model"]["extensions"])
    assert set(exts) <= found, (found, res.stdout)
    extra = found - set(exts)
    assert len(extra) <= 1, found
    for e in extra:  # an extra's parameters within their interval of zero
        from qcar_id.structure import ModelStructure

        for n in ModelStructure((e,), {}).param_names():
            if n in doc["std_errors"] and doc["std_errors"][n] is not None:
                assert abs(doc["model"]["parameters"][n]) <= 1.96 * doc["std_errors"][n] + 1e-12, n
    steps = doc["search"]["steps"]
    true_row = compare_fits([_rigs.true_document(exts, truth)], [held]).rows[0]
    for c in ("a_s", "a_u"):
        assert steps[-1]["heldout"][c] <= 1.1 * true_row["heldout"][c], (c, steps[-1], true_row)
        # the linear fit visibly worse
        assert steps[0]["heldout"][c] > 2.0 * true_row["heldout"][c], (c, steps[0], true_row)
    # the score test at the linear fit ranks a hidden extension first (no refit)
    first = max(steps[1]["candidates"], key=lambda r: r["score"] or 0.0)
    assert first["added"] in exts, steps[1]["candidates"]
    if rig == "lag":  # validate names it at the linear fit, on the held-out run
        from qcar_id.fit.search import suggest_extensions

        lin = tmp_path / "lin.json"
        assert CliRunner().invoke(app, ["fit", *map(str, train), "--wide", "--out", str(lin)]).exit_code == 0
        rows = suggest_extensions(lin, [held], candidates=tuple(CANDIDATES[5:].split(",")))
        assert rows[0]["extension"] == "actuator=lag" and rows[0]["p_value"] < 1e-6, rows
    # the path as a table on stdout
    assert "step" in res.stdout and steps[-1]["added"] in res.stdout


def _descendants(pid: int) -> set[int]:
    """The live processes below ``pid`` (psutil; else the parent links in /proc)."""
    try:
        import psutil
    except ImportError:
        psutil = None
    if psutil is not None:
        try:
            return {c.pid for c in psutil.Process(pid).children(recursive=True)}
        except psutil.NoSuchProcess:
            return set()
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = {c for c, pp in parents.items() if pp == p}
        todo += list(kids - out)
        out |= kids
    return out


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for its parent does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def test_ctrl_c_stops_the_search_and_its_workers(tmp_path):
    """Ctrl-C (to the process group, as a terminal sends it) while a step's candidates are
    fitted in two worker processes: exit 130 within 5 s, nothing written, no worker left."""
    import os
    import signal
    import subprocess
    import threading
    import time

    from test_interrupts import _CLI, DATA, ROOT, _check

    rig = DATA / "search_rig"
    out = tmp_path / "best.json"
    args = ["fit", str(rig / "train1.h5"), str(rig / "train2.h5"), "--model",
            "auto:friction=unsprung,actuator=lag,inerter", "--validate", str(rig / "heldout.h5"),
            "--wide", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-c", _CLI, *args], cwd=tmp_path,
                            env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    lines, ready = [], threading.Event()

    def pump():
        for line in proc.stderr:
            lines.append(line)
            if "score test" in line:  # step 1: the pool's workers run the candidate fits
                ready.set()

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    try:
        assert ready.wait(300), "".join(lines)
        t_end = time.monotonic() + 60
        while len(kids := _descendants(proc.pid)) < 2 and time.monotonic() < t_end:
            time.sleep(0.05)
        assert len(kids) >= 2, kids  # the two workers
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=30)
        waited = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    th.join(5)
    _check(rc, "".join(lines), waited, [out, tmp_path / "best.search.png"], cwd=tmp_path)
    left = {k for k in kids if _alive(k)}
    assert not left, f"worker processes left running: {left}"


# --- issue 28: the search on the Dask engine (--scheduler, as batch) -----------------------

def test_the_search_on_a_dask_cluster_is_the_local_search(small_records, cluster, tmp_path):
    """``fit --model auto --scheduler ADDR`` runs each step's candidate fits as tasks on the
    cluster (the scheduler's task stream shows them) and gives the document of the search in
    this process, number for number (the same fits, on the same records)."""
    pytest.importorskip("distributed")
    import time

    from distributed import Client

    tr, held = str(small_records["train"]), str(small_records["held"])
    args = ["fit", tr, "--model", "auto:inerter,friction=unsprung", "--validate", held, "--wide"]
    r = CliRunner()
    local, remote = tmp_path / "local.json", tmp_path / "remote.json"
    res = r.invoke(app, [*args, "--out", str(local)])
    assert res.exit_code == 0, res.output
    with Client(cluster) as c:
        c.get_task_stream()  # the first call installs the scheduler's task stream
        t0 = time.time()
        res = r.invoke(app, [*args, "--out", str(remote), "--scheduler", cluster])
        assert res.exit_code == 0, res.output
        names = [t.get("key") for t in c.get_task_stream(start=t0)]
    ran = [k for k in names if "_run_candidate" in str(k)]
    a, b = json.loads(local.read_text()), json.loads(remote.read_text())

    def same(x, y, where="search"):  # the search's numbers to 1e-9, wall times aside
        if isinstance(x, dict):
            assert set(x) == set(y), where
            for k in x:
                if k not in ("time_s", "total_s", "provenance"):
                    same(x[k], y[k], f"{where}.{k}")
        elif isinstance(x, list):
            assert len(x) == len(y), where
            for i, (u, v) in enumerate(zip(x, y, strict=True)):
                same(u, v, f"{where}[{i}]")
        elif isinstance(x, float) and isinstance(y, float):
            assert y == pytest.approx(x, rel=1e-9, abs=1e-300), where
        else:
            assert x == y, where

    assert len(ran) == a["search"]["fits_run"] - 1, names  # every candidate fit, not the linear
    same(a["search"]["steps"], b["search"]["steps"])
    same(a["parameters"], b["parameters"], "parameters")
    # with --workers (local processes) it is refused: one of the two
    line = _one_error_line(r.invoke(app, [*args, "--scheduler", cluster, "--workers", "2"]), 2)
    assert "--scheduler" in line and "--workers" in line
    line = _one_error_line(r.invoke(app, ["fit", tr, "--scheduler", cluster]), 2)
    assert "--model auto" in line
