"""Timing helpers for the bench scripts: per-call samples, median and p99, in microseconds."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable

import numpy as np


def sample(fn: Callable[[], object], n: int, warmup: int = 50) -> np.ndarray:
    """Wall time of ``n`` calls of ``fn`` [us], one sample per call (GC off while timing)."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    clock = time.perf_counter_ns
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for i in range(n):
            t0 = clock()
            fn()
            out[i] = clock() - t0
    finally:
        if gc_was:
            gc.enable()
    return out / 1e3


def summary(samples_us: np.ndarray) -> dict[str, float]:
    return {
        "median_us": float(np.median(samples_us)),
        "p99_us": float(np.percentile(samples_us, 99)),
        "n": int(samples_us.size),
    }


def row(name: str, samples_us: np.ndarray) -> str:
    s = summary(samples_us)
    return f"{name:<46} median {s['median_us']:9.2f} us   p99 {s['p99_us']:9.2f} us   (n={s['n']})"
