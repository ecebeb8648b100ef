"""What a model's metadata says about its inputs: the table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gdn_core.model_metadata import knows_the_table, validate_metadata

SHIPPED = Path(__file__).resolve().parents[2] / "models" / "gdn-default" / "metadata.json"


@pytest.fixture
def metadata():
    return json.loads(SHIPPED.read_text())


def test_a_model_knows_the_table_from_its_data_or_its_input_points(metadata):
    floating = {
        **metadata,
        "table_points": 0,
        "dataset": {"name": "default", "extra": [{"name": "extra"}]},
    }
    assert not knows_the_table(floating)
    assert knows_the_table({**floating, "dataset": {"name": "table", "extra": []}})
    assert knows_the_table(
        {**floating, "dataset": {"name": "default", "extra": [{"name": "table"}]}}
    )
    assert knows_the_table({**floating, "table_points": 128})


def test_table_points_is_optional_but_typed(metadata):
    metadata.pop("table_points", None)
    validate_metadata(metadata)  # models exported before the field: 0
    with pytest.raises(ValueError, match="table_points"):
        validate_metadata({**metadata, "table_points": "128"})
