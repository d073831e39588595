"""Interleaved per-call timing for the benchmarks (:mod:`safe_envs.benchmarks`)."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Hashable, Mapping
from typing import TypeVar

import numpy as np

#: a column's key
Key = TypeVar("Key", bound=Hashable)


def time_rounds(
    columns: Mapping[Key, Callable[[], object]], calls: int, warmup: int, rounds: int
) -> dict[Key, np.ndarray]:
    """Nanoseconds of every call of every column (``calls`` each, after ``warmup`` calls).

    The calls are split into ``rounds`` blocks and the columns take turns block by block, so
    a slow phase of a noisy, shared machine hits every column alike; garbage collection is off
    while timing.
    """
    for fn in columns.values():
        for _ in range(warmup):
            fn()
    samples = {key: np.empty(calls, dtype=np.int64) for key in columns}
    bounds = np.linspace(0, calls, rounds + 1).astype(int)
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        for k in range(rounds):
            lo, hi = bounds[k], bounds[k + 1]
            for key, fn in columns.items():
                out = samples[key]
                for i in range(lo, hi):
                    t0 = clock()
                    fn()
                    out[i] = clock() - t0
    finally:
        gc.enable()
    return samples
