"""Force KPIs on known logs."""

import numpy as np
import pytest

from cadless.errors import EmptyRegionError
from cadless.evaluate.force import force_curve, force_kpis
from cadless.robot.execution import ExecutionLog


def _log(force, contact=None, following=None):
    n = len(force)
    t = np.arange(n) * 0.002
    fol = np.ones(n, bool) if following is None else following
    return ExecutionLog(t, np.zeros((n, 3)), np.asarray(force, float), np.full(n, 5.0), fol, t * 0.02,
                        np.zeros(n, np.int64), {}, contact=contact)


def test_kpis_exact():
    f = np.r_[np.full(90, 5.0), np.zeros(10)]
    k = force_kpis(_log(f))
    assert k["mean_n"] == pytest.approx(4.5) and k["min_n"] == 0 and k["max_n"] == 5
    assert k["contact_lost_time_fraction"] == pytest.approx(0.1)
    assert k["contact_lost_path_fraction"] == pytest.approx(10 / 99, rel=1e-6)
    assert k["setpoint_n"] == 5.0 and k["contact_source"].startswith("force")
    phys = force_kpis(_log(np.full(100, 5.0), contact=np.r_[np.ones(50, bool), np.zeros(50, bool)]))
    assert phys["contact_lost_time_fraction"] == pytest.approx(0.5) and phys["contact_source"] == "physical"


def test_following_phase_only_and_curve():
    fol = np.r_[np.zeros(20, bool), np.ones(80, bool)]
    f = np.r_[np.full(20, 100.0), np.full(80, 5.0)]
    k = force_kpis(_log(f, following=fol))
    assert k["max_n"] == 5.0 and k["samples"] == 80
    c = force_curve(_log(f, following=fol), max_points=10)
    assert len(c["time_s"]) <= 10 and c["time_s"][0] == 0.0
    with pytest.raises(EmptyRegionError):
        force_kpis(_log(f, following=np.zeros(100, bool)))
