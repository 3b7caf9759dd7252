import json
import math
from pathlib import Path

import numpy as np

from ulc_teleop import report_json


def test_reports_are_strict_json_with_nothing_measured_as_null():
    text = report_json.dumps({"rate": float("nan"), "worst": -math.inf, "array": np.array([1.5, np.nan]),
                              "count": np.int64(3), "nested": [{"x": np.float32(0.5)}], "path": Path("/x")})
    assert json.loads(text) == {"rate": None, "worst": None, "array": [1.5, None], "count": 3, "nested": [{"x": 0.5}], "path": "/x"}
    json.loads(text, parse_constant=lambda name: (_ for _ in ()).throw(ValueError(name)))  # no NaN / Infinity words
