"""The command line a new user meets: every command has a description, every option a help
text with its default (or "required"), and options with a unit in their name state it."""

from __future__ import annotations

import argparse
import re

import pytest

from cadless.cli import _parser, main

#: Option name endings and the unit their help must name.
UNITS = {"-mm-s": "mm/s", "-mm": "mm", "-deg": "deg", "-s": " s", "-kg": "kg"}


def _subcommands():
    p = _parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices.items())


@pytest.mark.parametrize("name, sp", _subcommands(), ids=[n for n, _ in _subcommands()])
def test_every_command_and_option_explains_itself(name, sp):
    assert sp.description and len(sp.description) > 60, f"{name}: no description"
    problems = []
    for a in sp._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        label = "/".join(a.option_strings) or a.dest
        text = a.help or ""
        if not text:
            problems.append(f"{label}: no help")
            continue
        takes_value = a.nargs != 0
        if a.option_strings and takes_value and not a.required and not ("default" in text or "required" in text):
            problems.append(f"{label}: no default stated")
        if a.option_strings and a.required and "required" not in text:
            problems.append(f"{label}: required but not said so")
        for end, unit in UNITS.items():
            if takes_value and any(o.endswith(end) for o in a.option_strings):
                if unit not in text and not (end == "-s" and any(o.endswith("-mm-s") for o in a.option_strings)):
                    problems.append(f"{label}: unit {unit.strip()} not stated")
                break
    assert problems == [], f"{name}: {problems}"


def test_job_help_points_into_the_repository(capsys):
    with pytest.raises(SystemExit):
        main(["run", "-h"])
    text = capsys.readouterr().out
    assert "docs/jobs.md" in text and "contracts section 5" not in text
    assert "--voxel-mm" in text and "default" in text.split("--voxel-mm", 2)[2].split("--", 1)[0]


def test_building_the_parsers_imports_no_registry_and_choices_still_check():
    """Start-up: argparse lists an option's choices as it is added; the registries behind them
    (exporters, simulator sensors, pose sources...) are imported only when a value is checked."""
    import subprocess
    import sys

    code = ("import sys; from cadless.cli import _parser; p = _parser(); "
            "print(sorted(m for m in ('cadless.robot.exporters', 'cadless.scan.sensor', 'cadless.poses.source', "
            "'cadless.scan.simulate') if m in sys.modules)); "
            "p.parse_args(['simulate', 'x', '--sensor', 'nope'])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "[]", r.stdout + r.stderr
    assert r.returncode == 2 and "invalid choice: 'nope' (choose from 'd415', 'd435', 'kinect')" in r.stderr
