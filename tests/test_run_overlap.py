"""What `cadless run` overlaps and what it skips (docs/architecture.md, "What runs alongside
what"): the overlaps leave the results as they were; the early working volume is inferred only
when table mode can keep it."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest

from cadless.config import RunConfig
from cadless.pipeline import _early_volume_usable


@pytest.mark.parametrize("mode, scene_kind, usable", [
    ("auto", None, True),            # nothing implied: the views may converge on a part on a table
    ("auto", "tabletop", True),
    ("auto", "shelf-bin", False),    # an APC bin: scene mode, the inferred volume is never kept
    ("auto", "room", False),
    ("table", "shelf-bin", True),    # asked for table mode: the source's hint does not decide
])
def test_the_early_volume_is_inferred_only_when_table_mode_can_keep_it(mode, scene_kind, usable):
    cfg = RunConfig()
    cfg = dataclasses.replace(cfg, extraction=dataclasses.replace(cfg.extraction, mode=mode))
    meta = {} if scene_kind is None else {"source": {"scene_kind": scene_kind, "dataset": "test"}}
    assert _early_volume_usable(cfg, SimpleNamespace(meta=meta)) is usable
