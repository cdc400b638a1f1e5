"""Export the app's OpenAPI document to api_schema/openapi.json (`make openapi`).
tests/test_service_api.py fails when the committed file differs from what the app serves."""

import json
import sys
from pathlib import Path

PATH = Path(__file__).resolve().parents[1] / "api_schema" / "openapi.json"


def document() -> str:
    from service.app import create_app
    from service.settings import Settings

    return json.dumps(create_app(Settings()).openapi(), indent=2, ensure_ascii=False) + "\n"


def main() -> int:
    PATH.write_text(document())
    print(f"wrote {PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
