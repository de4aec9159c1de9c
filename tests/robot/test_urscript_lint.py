"""The URScript linter catches what a controller or an integrator would reject."""

from __future__ import annotations

import pytest

from cadless.robot.urscript_lint import lint_urscript

GOOD = """def prog():
  set_tcp(p[0, 0, 0.1, 0, 0, 0])
  force_mode_set_damping(0.1)
  force_mode_set_gain_scaling(1.0)
  zero_ftsensor()
  force_mode(p[0, -0.47, 0.04, 0, 3.14, 0], [0, 0, 1, 0, 0, 0], [0, 0, 10, 0, 0, 0], 2, [0.01, 0.01, 0.01, 0.17, 0.17, 0.17])
  movep(p[0.002, -0.47, 0.04, 0, 3.14, 0], a=0.5, v=0.02, r=0.0008)
  movep(p[0.004, -0.47, 0.04, 0, 3.14, 0], a=0.5, v=0.02, r=0)
  end_force_mode()
  movel(p[0.004, -0.47, 0.06, 0, 3.14, 0], a=0.5, v=0.05)
end
"""


def test_clean_program_passes():
    assert lint_urscript(GOOD) == []


@pytest.mark.parametrize("old, new, message", [
    ("  end_force_mode()\n", "", "missing end_force_mode"),
    ("end\n", "", "never closed"),
    ("  zero_ftsensor()\n", "  zero_ft_sensor()\n", "unknown function zero_ft_sensor"),
    ("force_mode_set_damping(0.1)", "force_mode_set_damping(1.5)", "expected a number in 0..1"),
    ("force_mode_set_gain_scaling(1.0)", "force_mode_set_gain_scaling(2.5)", "expected a number in 0..2"),
    ("[0, 0, 1, 0, 0, 0], [0, 0, 10", "[0, 0, 2, 0, 0, 0], [0, 0, 10", "selection vector"),
    ("[0, 0, 10, 0, 0, 0], 2,", "[0, 0, 10, 0, 0, 0], 4,", "type must be 1, 2 or 3"),
    ("[0, 0, 10, 0, 0, 0], 2,", "[0, 0, 45, 0, 0, 0], 2,", "above the limit 30 N"),
    ("[0, 0, 10, 0, 0, 0], 2,", "[5, 0, 10, 0, 0, 0], 2,", "non-compliant axis"),
    ("[0.01, 0.01, 0.01, 0.17", "[0.01, 0.01, 0, 0.17", "6 positive numbers"),
    ("[0.01, 0.01, 0.01, 0.17", "[0.01, 0.01, 0.05, 0.17", "speed limit 0.05 m/s on compliant axis"),
    ("r=0.0008", "r=0.0015", "blend radius 0.0015 m not below half the segment"),
    ("v=0.02, r=0)", "v=0.3, r=0)", "speed v=0.3 outside"),
    ("  zero_ftsensor()\n", "", "force_mode before zero_ftsensor"),
    ("  force_mode_set_damping(0.1)\n", "", "before force_mode_set_damping"),
    ("movep(p[0.002", "movel(p[0.002", "movel while in force mode"),
    ("movep(p[0.002, -0.47, 0.04, 0, 3.14, 0], a=0.5", "movep(p[0.002, -0.47, 0.04, 0, 3.14], a=0.5", "6 numbers"),
    ("a=0.5, v=0.05)", "a=0.5, v=0.05, speed=1)", "unknown keyword argument speed"),
    ("  set_tcp(p[0, 0, 0.1, 0, 0, 0])\n", "  set_tcp(p[0, 0, 0.1, 0, 0, 0], 1)\n", "set_tcp takes 1..1 arguments"),
    ("  end_force_mode()\n", "  end_force_mode()\n  end\n", "'end' without an open block"),
])
def test_lint_catches(old, new, message):
    assert old in GOOD
    issues = lint_urscript(GOOD.replace(old, new, 1))
    assert any(message in str(i) for i in issues), [str(i) for i in issues]


def test_user_functions_and_arity():
    text = "def prog():\n  def f(a, b):\n    sleep(a)\n  end\n  f(1)\nend\n"
    assert any("f takes 2 arguments, got 1" in str(i) for i in lint_urscript(text))
