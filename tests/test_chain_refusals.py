"""A measurement chain a consumer cannot apply, through the command line: one line on stderr
naming the record, the channel, the attribute and its value, exit 3 (RecordError), no
traceback."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

LP = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}


def _file(tmp_path, attrs, name="bench"):
    r = random_record(QuarterCarParams.preset("thesis"), RandomSettings(duration_s=3, fs=500, seed=2),
                      SensorSettings(noise=0.01), positions=True)
    path = tmp_path / f"{name}.h5"
    write_records(path, Record(r.channels, r.sample_rate_hz, name=name, channel_attrs=attrs))
    return path


CASES = [
    # (attributes, command after FILE, what the line names)
    ({"a_s": {"lowpass_hz": 20.0, "lowpass_method": "moving average", "lowpass_order": 2}},
     ["fit"], ["channel a_s", "lowpass_method 'moving average'", "20 Hz"]),
    ({"a_s": {"lowpass_hz": 20.0, "lowpass_method": "moving average", "lowpass_order": 2}},
     ["fit", "--model", "friction=unsprung"], ["channel a_s", "lowpass_method 'moving average'"]),
    ({"a_u": {"derived_from": "w_dot", "derivative_order": 1, **LP, "lowpass_hz": 20.0}},
     ["validate"], ["channel a_u", "derived_from 'w_dot'", "derivative_order 1"]),
    ({"a_s": {"ac_coupling_hz": 400.0}}, ["fit"], ["channel a_s", "ac_coupling_hz 400.0", "250 Hz"]),
    ({"a_s": {"ac_coupling_hz": 0.0}}, ["fit", "--model", "friction=unsprung"],
     ["channel a_s", "ac_coupling_hz 0.0"]),
    ({"w": {"ac_coupling_hz": 0.2}}, ["fit", "--model", "friction=unsprung"],
     ["input w", "ac_coupling_hz 0.2 Hz"]),
    ({"w": {"lowpass_hz": 20.0, **LP}}, ["validate-ext"], ["input w", "low-pass filtered at 20 Hz"]),
]


@pytest.mark.parametrize(("attrs", "cmd", "names"), CASES)
def test_a_chain_the_consumer_cannot_apply_is_one_line_exit_3(tmp_path, attrs, cmd, names):
    path = _file(tmp_path, attrs)
    if cmd[0] == "fit":
        args = ["fit", str(path), *cmd[1:], "-o", str(tmp_path / "fit.json")]
    elif cmd[0] == "validate":
        args = ["validate", "thesis", str(path)]
    else:  # an extended model's parameter file
        doc = tmp_path / "ext.json"
        import json

        P = QuarterCarParams.preset("thesis")
        doc.write_text(json.dumps({**json.loads(P.to_json()),
                                   "model": {"extensions": ["friction=unsprung"],
                                             "parameters": {"Ff_u": 10.0}}}))
        args = ["validate", str(doc), str(path)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 3, (res.exit_code, res.output)
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in res.output, err
    assert "bench" in err, err  # the record
    for n in names:
        assert n in err, (n, err)
    assert not (tmp_path / "fit.json").exists()
