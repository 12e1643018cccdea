"""`iap schema`: the JSON Schema of scenario files."""

from __future__ import annotations

import json

from iap.scenario.schema import Scenario


def schema() -> None:
    """Print the JSON Schema that scenario TOML files are validated against."""
    print(json.dumps(Scenario.model_json_schema(), indent=2))
