"""JSON for other programs: always valid JSON.

Why not ``json.dumps`` as it is: Python writes a mean of no decisions as ``NaN``, which is not
JSON (``jq``, JavaScript's ``JSON.parse`` and most parsers refuse it). A number that is not
finite is ``null`` here — "no value" — and ``allow_nan=False`` makes sure no other slips through.
"""

from __future__ import annotations

import json
import math
from typing import Any


def finite(value: Any) -> Any:
    """``value`` with every float that is not finite made None, through dicts, lists, tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def strict_dumps(value: Any) -> str:
    """One document of strict JSON (no NaN, no Infinity)."""
    return json.dumps(finite(value), allow_nan=False)
