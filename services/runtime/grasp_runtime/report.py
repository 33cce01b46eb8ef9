"""One way every benchmark and evaluation prints its result: one JSON line, or key: value."""

from __future__ import annotations

import json
from typing import Any


def print_report(result: dict[str, Any], as_json: bool) -> None:
    """``--json``: the result as one JSON object on stdout; otherwise one ``key: value`` a line."""
    if as_json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
