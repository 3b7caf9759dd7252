"""The JSON the command-line reports write: strict, so any JSON reader takes it.

``json.dumps`` writes a NaN or an infinity as the bare words ``NaN`` and
``Infinity``, which are not JSON, and never asks ``default`` about floats.  A
report holds such values where nothing was measured (a rate over no time, a
latency no frame carried); here they become ``null``, and numpy scalars and
arrays plain numbers and lists.
"""

from __future__ import annotations

import json
import math

import numpy as np


def plain(value):
    """``value`` with every non-finite float as None and numpy values as Python ones (containers recursed)."""
    if isinstance(value, dict):
        return {key: plain(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [plain(item) for item in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        return plain(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(value, indent: int | None = 1) -> str:
    """Strict JSON text of a report (anything else it holds, a path say, as its string)."""
    return json.dumps(plain(value), indent=indent, allow_nan=False, default=str)
