"""The fit's covariance against the spread of its estimates over independent noise seeds.

The reference is the chi-square law.  With honest standard errors ``se`` the
error ``z = (estimate - truth) / se`` of each parameter is standard normal, so
the sum of ``z^2`` over ``n`` independent seeds is chi-square with ``n`` degrees
of freedom; with an honest covariance ``C`` the squared Mahalanobis distance
``e' C^-1 e`` of the seven-parameter error is chi-square with 7, summed over the
seeds with ``7 n``.  The noise is made here with numpy (white, a given fraction of
each channel's RMS), not by the package's sensor model.  The bounds are two-sided
99.8 % (per parameter: Bonferroni over the seven), so a correct covariance fails
about one time in 250; 60 seeds catch standard errors some 25 % off in one
parameter (a complex/real or degrees-of-freedom count; one pooled variance for
channels of different noise, which made b_s and b_u 30 % too narrow below).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from qcar_id.fit import FitOptions, fit_records
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.records import Record
from qcar_id.simulate import RandomSettings, random_record

TRUTH = QuarterCarParams.from_mapping(
    json.load(open("datasets/reference/thesis_random_clean.truth.json"))["true_params"])
CHANNELS = ("a_s", "a_u", "F_t")


@pytest.fixture(scope="module")
def clean():
    return random_record(TRUTH, RandomSettings(duration_s=5.0, seed=11))


def _noisy(clean, noise, seed):
    rng = np.random.default_rng([2024, seed])
    chans = dict(clean.channels)
    for c, frac in zip(CHANNELS, noise, strict=True):
        x = clean.channels[c]
        chans[c] = x + frac * np.sqrt(np.mean(x**2)) * rng.standard_normal(x.size)
    return Record(chans, clean.sample_rate_hz, name=f"seed{seed}")


@pytest.mark.parametrize("domain,noise,seeds", [
    # equal noise: the frequency domain's complex bins (a real/complex or degrees-of-freedom
    # count off shows here); the time domain's covariance is checked by its case below
    ("frequency", (0.01, 0.01, 0.01), 60),
    # channels of different noise: one pooled variance is off by a factor 0.6-2 here
    ("frequency", (0.005, 0.01, 0.04), 60),
    ("time", (0.005, 0.01, 0.04), 60),
])
def test_covariance_matches_the_spread_over_noise_seeds(clean, domain, noise, seeds):
    opts = FitOptions(domain=domain, channels=CHANNELS, initial=TRUTH)
    truth = TRUTH.as_array()
    d2, z = [], []
    for s in range(seeds):
        r = fit_records(_noisy(clean, noise, s), opts)
        assert r.success and r.scale_identified
        se = np.array([r.std_errors[n] for n in PARAM_NAMES])
        C = r.correlation * np.outer(se, se)
        e = r.params.as_array() - truth
        z.append(e / se)
        d2.append(float(e @ np.linalg.solve(C, e)))
        # each channel's residual variance is its injected noise fraction, squared
        s2 = np.array([c["sigma2"] for c in r.channel_sigma2])
        n_obs = np.array([c["n_obs"] for c in r.channel_sigma2])
        assert np.all(np.abs(s2 / np.square(noise) - 1) < 5 * np.sqrt(2 / n_obs))
    z2 = np.sum(np.square(z), axis=0)
    lo, hi = stats.chi2.ppf([0.001 / 7, 1 - 0.001 / 7], seeds)
    bad = {n: round(v / seeds, 2) for n, v in zip(PARAM_NAMES, z2, strict=True) if not lo < v < hi}
    assert not bad, f"mean z^2 outside {lo / seeds:.2f}-{hi / seeds:.2f}: {bad}"
    total, dof = float(np.sum(d2)), 7 * seeds
    lo, hi = stats.chi2.ppf([0.001, 0.999], dof)
    assert lo < total < hi, (total / dof, lo / dof, hi / dof)
