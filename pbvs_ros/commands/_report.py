"""How commands print a run's summary: one JSON object, or aligned `key value` lines."""
from __future__ import annotations

import json

from pbvs_ros.report.summary import json_value


def print_summary(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(json_value(summary), allow_nan=False))
        return
    width = max(len(key) for key in summary)
    for key, value in summary.items():
        print(f"{key:<{width}}  {value}")
