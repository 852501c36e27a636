"""The fits of the shipped records stay what they were (to 1e-9 relative).

Guards the time-domain and frequency-domain fits against changes of their
numerics (chunked evaluation, new kernels) that should not move the answer.
The reference values were obtained on branch main at commit 3d1f1d6, before
the chunked time-domain kernel, by::

    rec = read_record("datasets/<name>.h5")
    fit_records(rec, FitOptions(domain=<domain>)).params.as_array()

(default options: channels a_s,a_u, Hermite hold, thesis-initial start).  They
are not the truth of the simulation (m_s = 241.08 kg, ...); they are the
converged optimum of that solver, which a change of the evaluation order of
the sums may move by rounding only (IPOPT stops at tol 1e-10 relative of the
normalised cost, so the parameters agree far below 1e-9).
"""

from __future__ import annotations

import numpy as np
import pytest

from qcar_id.fit import FitOptions, fit_records
from qcar_id.records import read_record

REFERENCE = {
    ("rig_random", "time"): [241.07999761315992, 35.999999640602, 39600.00039325954,
                             307999.9969234217, 1680.0000167876424, 120.00000118973048,
                             11.999999433635455],
    ("rig_random", "frequency"): [241.07999759078268, 35.99999964003987, 39600.00039581927,
                                  307999.9969196661, 1680.0000167991827, 120.00000119931285,
                                  12.000000074738725],
    ("clean_random", "time"): [241.07999761325306, 35.99999964069206, 39600.000392892,
                               307999.9969232588, 1680.0000167872947, 120.00000118963685,
                               11.999996616925717],
    ("clean_random", "frequency"): [241.0799975913685, 35.999999640062555, 39600.000395719755,
                                    307999.9969202935, 1680.0000167988546, 120.00000119906247,
                                    11.999999804529391],
}


@pytest.mark.parametrize(("name", "domain"), sorted(REFERENCE))
def test_shipped_fit_unchanged(name, domain):
    rec = read_record(f"datasets/{name}.h5")
    res = fit_records(rec, FitOptions(domain=domain))
    assert res.success
    np.testing.assert_allclose(res.params.as_array(), REFERENCE[(name, domain)], rtol=1e-9, atol=0)
