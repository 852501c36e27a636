"""What the compiled code is worth to a whole ``qcar-id fit`` process.

Run from the repository root::

    python benchmarks/bench_compiled.py [--repeat 5] [--cases fdpass,time,frequency,extended]

Each case runs one ``qcar-id fit`` of the shipped ``datasets/rig_random.h5`` as its own
process, in two ways taken in turn (so a change of the machine's load touches both), and
prints the best wall and CPU time (user + system, ``os.wait4`` of the child) of each and
their ratio:

* ``fdpass``: ``fit --domain frequency --wide`` with the compiled pass over the DFT bins
  (qcar_id/fit/_fdpass.py: the C loop with the model generated from the one definition)
  against the same process with the loop it replaced, whose model was derived by hand
  (benchmarks/fdpass_hand.c, main at 9e6b682, put in place of ``bin_pass`` before the
  command runs), and without a C pass (``bin_pass`` replaced by ``None``): the fit then
  evaluates the bins with the dense CasADi per-bin function, compiled and cached
  (qcar_id/fit/freqdomain.py ``_rj_function``);
* ``time``: ``fit --wide --detrend`` (time domain) compiled against
  ``QCAR_ID_NO_COMPILE=1`` (interpreted CasADi, numpy loops);
* ``frequency``: ``fit --domain frequency --wide`` the same two ways;
* ``extended``: ``fit --model friction=unsprung --wide --detrend`` the same two ways.

The cache (``$QCAR_ID_CACHE``, default a fresh folder of this run) is filled by one run of
each way first, so no row counts a compilation.  On a loaded machine compare the CPU
times and the ratios within one run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECORD = "datasets/rig_random.h5"
_PYCACHE = Path(tempfile.gettempdir()) / "qcar-bench-pycache"
_CLI = "import sys; from qcar_id.cli import main; sys.argv[0] = 'qcar-id'; sys.exit(main())"
#: the command without a compiled bin pass: the same CLI after ``bin_pass`` is replaced, so
#: freqdomain.py takes its CasADi path
_NO_FDPASS = "from qcar_id.fit import _fdpass; _fdpass.bin_pass = lambda *a: None; " + _CLI
#: the command with the package's pass, started the same way as the two below
_FDPASS = "from qcar_id.fit import _fdpass; " + _CLI
#: the command with the hand-written loop and hand-derived model the generated pass replaced
_HAND_FDPASS = """
from pathlib import Path
from qcar_id.fit import _compile, _fdpass
KIND = {"a_s": 0, "a_u": 1, "x_s": 2, "x_u": 3, "F_t": 4}
HAND = (Path("benchmarks") / "fdpass_hand.c").read_text()
def hand_bin_pass(channels, ac_flags, deg, K, filt=()):
    if any(filt) and deg >= 0:  # the hand C had no filtered transient term: CasADi then
        return None
    ncf = [_fdpass.n_coefficients(deg, a) for a in ac_flags]
    kinds = ", ".join(str(KIND[c]) for c in channels)
    src = (_fdpass._header(channels, ncf)
           + f"static const int KIND[{len(channels)}] = {{{kinds}}};\\n" + HAND)
    tag = "_".join(channels) + "_" + "_".join(map(str, ncf))
    lib = _compile.compiled_c("bench_fd_hand_" + tag, src, native=True)
    return _fdpass.BinPass(*_fdpass._entry(lib, len(channels), ncf), K)
_fdpass.bin_pass = hand_bin_pass
""" + _CLI

CASES = {
    "fdpass": (("fit", RECORD, "--domain", "frequency", "--wide"),
               ("generated model", {}, _FDPASS), ("hand C (9e6b682)", {}, _HAND_FDPASS),
               ("without (CasADi)", {}, _NO_FDPASS)),
    "time": (("fit", RECORD, "--wide", "--detrend"),
             ("compiled", {}, None), ("QCAR_ID_NO_COMPILE=1", {"QCAR_ID_NO_COMPILE": "1"}, None)),
    "frequency": (("fit", RECORD, "--domain", "frequency", "--wide"),
                  ("compiled", {}, None),
                  ("QCAR_ID_NO_COMPILE=1", {"QCAR_ID_NO_COMPILE": "1"}, None)),
    "extended": (("fit", RECORD, "--model", "friction=unsprung", "--wide", "--detrend"),
                 ("compiled", {}, None),
                 ("QCAR_ID_NO_COMPILE=1", {"QCAR_ID_NO_COMPILE": "1"}, None)),
}


def run(args, extra_env, prelude) -> tuple[float, float, int]:
    """Wall time (s), CPU time (user + system, s) and exit code of one child process
    (``prelude``: Python code run instead of ``-m qcar_id``, ending in the CLI)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONPYCACHEPREFIX": str(_PYCACHE),
           **extra_env}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    head = [sys.executable, "-c", prelude] if prelude else [sys.executable, "-m", "qcar_id"]
    t = time.perf_counter()
    p = subprocess.Popen([*head, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         env=env, cwd=ROOT)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    rc = os.waitstatus_to_exitcode(status)
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    if rc not in (0, 4):
        print(f"  FAILED ({rc}): {' '.join(args)}\n{err[-2000:]}", file=sys.stderr)
    return wall, ru.ru_utime + ru.ru_stime, rc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs of each way (best taken)")
    ap.add_argument("--cases", default="fdpass,time,frequency,extended")
    a = ap.parse_args(argv)
    if "QCAR_ID_CACHE" not in os.environ:
        os.environ["QCAR_ID_CACHE"] = tempfile.mkdtemp(prefix="qcar-bench-cache-")
    for case in a.cases.split(","):
        args, *ways = CASES[case]
        for _, env, nf in ways:  # fill the cache, import bytecode
            run(args, env, nf)
        got = {w[0]: [] for w in ways}
        for _ in range(a.repeat):
            for name, env, nf in ways:
                got[name].append(run(args, env, nf))
        load = os.getloadavg()
        print(f"{case}: qcar-id {' '.join(args)}  (best of {a.repeat}, load {load[0]:.2f} "
              f"on {os.cpu_count()} cores)")
        best = {k: (min(g[0] for g in v), min(g[1] for g in v)) for k, v in got.items()}
        for name, (wall, cpu) in best.items():
            print(f"  {name:<22} {wall:6.2f} s wall {cpu:6.2f} s cpu")
        (n0, b0), *rest = best.items()
        for n1, b1 in rest:
            print(f"  {n1} / {n0}: {b1[0] / b0[0]:.2f}x wall, {b1[1] / b0[1]:.2f}x cpu; "
                  f"{n0} saves {100 * (1 - b0[1] / b1[1]):.0f} % of the process's cpu")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
