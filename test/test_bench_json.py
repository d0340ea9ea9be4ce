"""`pbvs bench --json` prints valid JSON: a figure with nothing to measure is null, never NaN."""
import json

import numpy as np

from pbvs_ros.bench.loop import percentiles
from pbvs_ros.commands.bench import _json_safe


def test_an_empty_stage_is_null_and_every_nan_becomes_null():
    assert percentiles("stage_x", np.array([])) == {"stage_x_ms_p50": None, "stage_x_ms_p99": None}
    figures = {"a": float("nan"), "b": 1.5, "c": {"d": [float("inf"), 2]}, "e": "text", "f": 3}
    text = json.dumps(_json_safe(figures), allow_nan=False)  # raises on a NaN left anywhere
    assert json.loads(text) == {"a": None, "b": 1.5, "c": {"d": [None, 2]}, "e": "text", "f": 3}
