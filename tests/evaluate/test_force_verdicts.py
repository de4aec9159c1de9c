"""Force verdicts (issue 14): a peak above the limit or a force outside +-50 % of the setpoint fails."""

from __future__ import annotations

import numpy as np

from cadless.evaluate.force import force_kpis, force_verdicts
from cadless.robot.execution.backend import ExecutionLog


def _log(force_n: np.ndarray, setpoint_n: float = 10.0, touchdown: int = 100) -> ExecutionLog:
    n = len(force_n)
    t = np.arange(n) * 0.002
    following = np.arange(n) >= touchdown
    return ExecutionLog(t, np.zeros((n, 3)), force_n, np.full(n, setpoint_n), following, np.cumsum(following) * 1e-4,
                        np.zeros(n, np.int64), {}, contact=np.ones(n, bool))


def test_a_steady_force_passes_and_touchdown_spikes_do_not_count():
    rng = np.random.default_rng(0)
    f = 10 + rng.normal(0, 0.5, 2000)
    f[:100] = 60.0                        # an overshoot at touch-down, before following
    k = force_kpis(_log(f))
    assert k["outside_band_fraction"] == 0.0 and k["max_n"] < 15
    assert force_verdicts([k], max_force_n=30.0) == []


def test_a_peak_above_the_limit_fails_naming_it():
    f = np.full(2000, 10.0)
    f[1000:1004] = 124.0                  # four samples: inside the 5 % allowance, above the limit
    k = force_kpis(_log(f))
    problems = force_verdicts([k], max_force_n=30.0)
    assert len(problems) == 1 and "peak 124.0 N exceeds the limit 30 N" in problems[0]


def test_a_force_outside_the_band_for_long_fails():
    f = np.full(2000, 10.0)
    f[500:800] = 4.0                      # 16 % of the following phase below 5 N
    k = force_kpis(_log(f))
    assert abs(k["outside_band_fraction"] - 300 / 1900) < 1e-9
    problems = force_verdicts([k], max_force_n=30.0)
    assert len(problems) == 1 and "outside 5.0..15.0 N" in problems[0]
    f[500:800] = 10.0
    f[500:550] = 4.0                      # 2.6 %: within the allowance
    assert force_verdicts([force_kpis(_log(f))], max_force_n=30.0) == []


def test_the_band_is_judged_only_at_the_chosen_setpoints_the_peak_everywhere():
    low = np.full(2000, 2.0)
    low[500:1200] = 0.5                   # contact lost on a third of the path at 2 N
    own = np.full(2000, 10.0)
    k_low, k_own = force_kpis(_log(low, setpoint_n=2.0)), force_kpis(_log(own))
    assert force_verdicts([k_low, k_own], max_force_n=30.0, band_setpoints_n=(10.0,)) == []
    assert len(force_verdicts([k_low, k_own], max_force_n=30.0)) == 1      # judged everywhere by default
    own[800:1400] = 4.0
    problems = force_verdicts([k_low, force_kpis(_log(own))], max_force_n=30.0, band_setpoints_n=(10.0,))
    assert len(problems) == 1 and problems[0].startswith("force 10 N: outside 5.0..15.0 N")
    low[900:903] = 45.0                   # a peak above the limit fails at any setpoint
    problems = force_verdicts([force_kpis(_log(low, setpoint_n=2.0)), k_own], max_force_n=30.0,
                              band_setpoints_n=(10.0,))
    assert len(problems) == 1 and "peak 45.0 N exceeds the limit 30 N" in problems[0]
