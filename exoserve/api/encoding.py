"""JSON bytes of the answers (orjson): plain data and NumPy arrays of finite floats.

No web framework here: the lane and trajectory processes write their answers with it.
"""

from __future__ import annotations

from typing import Any

import orjson

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def dumps(content: Any) -> bytes:
    """JSON bytes of plain data and NumPy arrays (orjson)."""
    return orjson.dumps(content, option=_OPTIONS)
