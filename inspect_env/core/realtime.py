"""Keeping Python's garbage collector out of a real-time loop.

A full (generation-2) collection traverses every tracked object of the process. With the
bridge's imports (numpy, mujoco, open3d, the policy) that is about 100k objects and took
85-94 ms here, most of the UR controller's 100 ms RTDE watchdog: the 30-minute soak on the
twin stopped twice on a stall of 0.15 and 0.55 s near the 27th minute, when the heap's growth
had set off a full collection. ``frozen_heap`` collects once before the loop and moves every
object alive into the permanent generation (``gc.freeze``); the loop's collections then see
only the objects made since, and a full one took 0.2 ms.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def frozen_heap() -> Iterator[None]:
    """Collect, then freeze the objects alive for the duration (``gc.unfreeze`` after)."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
