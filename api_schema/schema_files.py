"""JSON Schema files for the documents callers write by hand (constraints, options), kept next to
the models so pipelines can validate before they submit. `python -m api_schema.schema_files`
rewrites them; a test fails when they are stale."""

from __future__ import annotations

import json
from pathlib import Path

from api_schema.constraints import Constraints
from api_schema.options import SpliceOptions

HERE = Path(__file__).resolve().parent
FILES = {"constraints.schema.json": Constraints, "options.schema.json": SpliceOptions}


def render(model) -> str:
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", **model.model_json_schema()}
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


def main() -> None:
    for name, model in FILES.items():
        (HERE / name).write_text(render(model))
        print(f"wrote {HERE / name}")


if __name__ == "__main__":
    main()
