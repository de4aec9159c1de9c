"""cadless scan-until: the loop stops on its budget and reports every round (simulator, quarter size)."""

from __future__ import annotations

import json
import re

from cadless.cli import main


def test_scan_until_rounds_and_budget(tmp_path, capsys):
    out = tmp_path / "loop"
    assert main(["scan-until", str(out), "--image-scale", "0.25", "--first-views", "4", "--max-views", "2",
                 "--views-per-round", "2", "--coverage", "0.999"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("round ")]
    assert len(lines) == 2 and lines[0].startswith("round 0: 4 views") and lines[1].startswith("round 1: 6 views")
    assert "stop: 2 extra views (--max-views) used" in lines[1]
    est = [float(re.search(r"coverage estimate ([0-9.]+) %", ln).group(1)) for ln in lines]
    assert est[1] > est[0]  # the rescan views saw some of what the first scan missed
    acq = [float(re.search(r"acquisition ([0-9.]+) s", ln).group(1)) for ln in lines]
    assert acq[1] > acq[0] > 0
    m = json.loads((out / "run1" / "metrics.json").read_text())
    assert m["frames"] == 6 and [g["scans"] for g in m["gaps"]["coverage_by_group"]] == [1, 2]
    assert main(["scan-until", str(out)]) == 2  # an existing folder needs --overwrite
