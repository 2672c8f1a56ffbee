"""Rewrite the JSON exports of the table schemas: `python -m schemas`."""

import json
from pathlib import Path

from schemas.tables import ALL, to_json

if __name__ == "__main__":
    here = Path(__file__).parent
    for name, schema in ALL.items():
        (here / f"{name}.json").write_text(json.dumps(to_json(schema), indent=2) + "\n")
        print(f"wrote {here / (name + '.json')}")
