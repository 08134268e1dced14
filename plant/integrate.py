"""Fixed internal steps over one communication interval, time from an integer counter."""
from __future__ import annotations

import math


def substeps(interval: float, max_step: float) -> int:
    """Number of equal internal steps so that none is longer than max_step."""
    return max(1, math.ceil(interval / max_step * (1 - 1e-12)))
