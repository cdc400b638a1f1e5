"""The exported JSON Schemas match the models, and the documented example validates."""

from __future__ import annotations

import json

import pytest

from api_schema.constraints import Constraints
from api_schema.schema_files import FILES, HERE, render


@pytest.mark.parametrize("name", sorted(FILES))
def test_schema_file_is_current(name):
    assert (HERE / name).read_text() == render(FILES[name]), "stale: run python -m api_schema.schema_files"


def test_issue_example_parses():
    doc = {"pairs": [{"body_frame": 120, "hand_frame": 250}, {"body_frame": 400, "hand_frame": 790, "tolerance": 3}],
           "regions": [{"body": [600, 700], "hand": [1150, 1400]}]}
    parsed = Constraints.model_validate(doc)
    assert parsed.pairs[1].tolerance == 3 and parsed.regions[0].hand == (1150, 1400)
    assert json.loads((HERE / "constraints.schema.json").read_text())["properties"].keys() >= {"pairs", "regions"}
