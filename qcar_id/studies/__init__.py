"""The thesis's simulation studies of the open-loop estimator (sec. 4.4, 4.5).

Three tests (Table 4-3), made with :func:`qcar_id.simulate.random_record`
(``w``: white noise through the 6-pole 0.5-15 Hz band-pass Butterworth;
``F_d``: white noise through the 4-pole 2 Hz low-pass Butterworth; seeded):

* test 1 -- random ``w`` only;
* test 2 -- random ``F_d`` only;
* test 3 -- both (same noise streams as tests 1 and 2, so test 3 = 1 + 2).

Two plants produce the accelerations from those inputs:

* ``"exact"`` -- the continuous car simulated exactly (matrix exponential,
  noise held over 0.1 ms): what a rig would measure, noise-free;
* ``"tustin"`` -- the car discretised with the same Tustin map as the
  estimator, driven by ``w'`` with ``w`` its trapezoid integral (the
  appendix form, ``w`` a state): the thesis's "simulation in discrete
  time", where the ideal integrator is the plant's exact inverse.

Errors are Eq. 5.1 in dB: ``10 log10(mean(e^2) / P_ref)`` with ``P_ref`` the
mean square of the true signal in that test.  Where a test does not excite
a quantity (``w``, ``w'`` in test 2; ``F_d`` in test 1) its power in test 3
is the reference instead (marked ``*`` in the tables), so a stray estimate
of an absent input is measured against the size the input has when present.

Compute, then render:

* :mod:`.common` -- :class:`StudySettings`, :func:`study_records`, :func:`classify`;
* :mod:`.integrators` -- :func:`integrator_study` (sec. 4.4, each test with
  each integrator at :data:`THESIS_INTEGRATOR_SETTINGS`) ->
  :class:`IntegratorStudyResult`;
* :mod:`.sensitivity` -- :func:`sensitivity_study` (Table 4-4: each estimator
  parameter -20 % in turn, ideal integrator, cells classed ``negligible`` /
  ``small`` / ``significant`` beside :data:`THESIS_TABLE_4_4`) ->
  :class:`SensitivityResult`;
* :mod:`.text` -- :func:`integrators_report`, :func:`sensitivity_report` (pure);
* :mod:`.plot` -- the per-test figures and the one-page grid of the integrator study.
"""

from __future__ import annotations

from .common import CLASS_THRESHOLDS_DB, ESTIMATES, TESTS, StudySettings, classify, study_records
from .integrators import THESIS_INTEGRATOR_SETTINGS, IntegratorStudyResult, integrator_study
from .plot import integrator_plot_paths, plot_integrator_grid, plot_integrator_study
from .sensitivity import THESIS_TABLE_4_4, SensitivityResult, sensitivity_study
from .text import integrators_report, sensitivity_report

__all__ = [
    "CLASS_THRESHOLDS_DB",
    "ESTIMATES",
    "TESTS",
    "THESIS_INTEGRATOR_SETTINGS",
    "THESIS_TABLE_4_4",
    "IntegratorStudyResult",
    "SensitivityResult",
    "StudySettings",
    "classify",
    "integrator_plot_paths",
    "integrator_study",
    "integrators_report",
    "plot_integrator_grid",
    "plot_integrator_study",
    "sensitivity_report",
    "sensitivity_study",
    "study_records",
]
