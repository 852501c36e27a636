"""Make the example rig logs ``run1.csv`` and ``run2.csv`` (seeded: the same bytes every time).

Two runs of the thesis car (preset ``thesis``) on a rig as a rig engineer logs them: 20 s at
500 Hz, a time column in seconds, accelerations in g with the wheel accelerometer mounted
upside down, the actuator (road) position in mm and a load cell in kN that keeps the static
load.  Run 2 has another seed (another random input): it is the held-out run.  Usage, from the
repository root: ``python datasets/rig_csv/make.py``.
"""

from pathlib import Path

import numpy as np

from qcar_id.params import load_params
from qcar_id.records import G0
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

HERE = Path(__file__).resolve().parent
p = load_params("thesis")
static_N = (p.m_s + p.m_u) * G0

for run, seed in ((1, 21), (2, 22)):
    rec = random_record(p, RandomSettings(duration_s=20.0, fs=500.0, seed=seed),
                        SensorSettings(noise=0.01))
    c = rec.channels
    t = np.arange(rec.n) / rec.sample_rate_hz
    cols = {
        "time_s": t,
        "acc_body_g": c["a_s"] / G0,
        "acc_wheel_g": -c["a_u"] / G0,  # mounted upside down
        "actuator_mm": c["w"] * 1e3,
        "load_cell_kN": (c["F_t"] + static_N) / 1e3,  # compression positive, static load kept
    }
    lines = [f"# quarter-car rig, run {run}, 500 Hz", ",".join(cols)]
    rows = np.column_stack(list(cols.values()))
    lines += [",".join(f"{v:.9g}" for v in row) for row in rows]
    (HERE / f"run{run}.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
