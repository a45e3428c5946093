"""Bit-for-bit comparison of floats (the written-out kernels against their loops)."""

from __future__ import annotations

import struct


def bits(x) -> object:
    """A float, list or tuple as the bytes of its floats (so -0.0 != 0.0 and NaN == NaN)."""
    if isinstance(x, (list, tuple)):
        return [bits(v) for v in x]
    if isinstance(x, float):
        return struct.pack("<d", x)
    return x
