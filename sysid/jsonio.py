"""Plain JSON values from numpy-laden Python data.

Result files are written with `allow_nan=False`, so that every reader (JavaScript,
jq, strict parsers) can load them: values that have no number, NaN and +-inf, are
written as null. The caller decides what null means (for a standard error: none
could be given).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def json_safe(x: Any) -> Any:
    """`x` with numpy arrays and scalars as lists and Python numbers; NaN and inf as None.

    Dict keys become strings; tuples become lists; anything else is left as it is.
    """
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    # bool before int: bool is a subclass of int, and must stay true/false.
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x
