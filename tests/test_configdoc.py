"""Every key of config.yaml is documented, and docs/config.md is generated from the same text."""

from pathlib import Path

import yaml

from cadless.config import RunConfig
from cadless.configdoc import config_keys, markdown


def _keys(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict) and k != "job":
            yield from _keys(v, f"{prefix}{k}.")
        else:
            yield prefix + k


def test_every_config_key_has_a_meaning():
    docs = {k.key: k for k in config_keys()}
    keys = list(_keys(yaml.safe_load(RunConfig().to_yaml())))
    assert len(keys) > 80
    missing = [k for k in keys if k not in docs or not docs[k].text]
    assert missing == []


def test_docs_config_md_is_current():
    doc = Path(__file__).resolve().parents[1] / "docs" / "config.md"
    assert doc.read_text() == markdown(), "regenerate: python -m cadless.configdoc > docs/config.md"
