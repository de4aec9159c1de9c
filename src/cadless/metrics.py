"""``metrics.json`` (contracts section 3): read it, and replace sections of it atomically.

``cadless run`` writes the file (:class:`cadless.pipeline.RunMetrics`); ``cadless evaluate``
and ``cadless plan`` add or replace sections (``accuracy``, ``pose_accuracy``,
``trajectory_accuracy``, ``force``, ``planning``) with :func:`update_metrics`, which keeps
every other key as it was. This module is a leaf.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from cadless.errors import InputError
from cadless.jsonio import read_json
from cadless.outdir import write_atomic

METRICS_FORMAT = "cadless-metrics"
METRICS_VERSION = 1
#: A metrics document: JSON-ready values by key.
MetricsDoc = dict[str, object]


def read_metrics(path: str | os.PathLike) -> MetricsDoc:
    """The parsed ``metrics.json`` at ``path``.

    Raises
    ------
    InputError
        If it is missing (``run `cadless run` first``), not JSON or not a JSON object.
    """
    data = read_json(path, "metrics file not found (run `cadless run` first)")
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data


def metrics_text(doc: MetricsDoc) -> str:
    """The text of a metrics document as every command writes it."""
    return json.dumps(doc, indent=1)


def write_metrics(path: str | os.PathLike, doc: MetricsDoc) -> Path:
    """Write (or replace, atomically) ``metrics.json``."""
    return write_atomic(path, metrics_text(doc))


def update_metrics(path: str | os.PathLike, **sections: object) -> MetricsDoc:
    """Set the given top-level sections of ``metrics.json`` (the others kept); returns the new document."""
    doc = read_metrics(path)
    doc.update(sections)
    write_metrics(path, doc)
    return doc
