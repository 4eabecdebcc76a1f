"""Block pacing against a monotonic reference: block k is due at t0 + (k - k0) * block / rtf.

The schedule is computed from the anchor, never by accumulating sleeps, so there is no drift. A late
block is still produced (never dropped) and counted; the caller produces due blocks back to back.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

LATENESS_WINDOW = 4096  # blocks kept for the percentile statistics
MIN_TICK_NS = 1_000_000  # shortest overrun threshold: above rtf 20 (at 0.02 s blocks) blocks are < 1 ms apart
MAX_PERIOD_NS = 2**62  # a block period must be a representable int64 nanosecond count


class Pacer:
    """Schedule and lateness bookkeeping for one block size; rtf 0 means 'as fast as possible'."""

    def __init__(self, block_ns: int, rtf: float, min_tick_ns: int = MIN_TICK_NS):
        self.block_ns = int(block_ns)  # wall duration of one block at rtf 1
        self.rtf = self._checked(rtf)
        self.min_tick_ns = int(min_tick_ns)
        self.overruns = 0  # blocks finished more than one tick (block period, >= min tick) after due
        self.last_lateness_ns = 0
        self.max_lateness_ns = 0
        self._lateness = deque(maxlen=LATENESS_WINDOW)
        self._t0 = None
        self._k0 = 0

    @property
    def anchored(self) -> bool:
        return self._t0 is not None

    def period_ns(self) -> int:
        """Wall time between two blocks at the current rtf (0 when unpaced)."""
        return 0 if self.rtf == 0.0 else round(self.block_ns / self.rtf)

    def tick_ns(self) -> int:
        """Block period, at least the minimum tick: the overrun threshold (0 when unpaced)."""
        period = self.period_ns()
        return 0 if period == 0 else max(period, self.min_tick_ns)

    def anchor(self, t0_ns: int, k: int) -> None:
        """Block ``k`` is due at ``t0_ns``; later blocks follow at the block period."""
        self._t0, self._k0 = int(t0_ns), int(k)

    def set_rtf(self, rtf: float) -> None:
        """New pacing; the schedule is re-anchored at the next call of the timer."""
        self.rtf = self._checked(rtf)
        self._t0 = None

    def _checked(self, rtf) -> float:
        """``rtf`` if it gives a representable block period (the node's parameter check is the first line)."""
        rtf = float(rtf)
        if rtf != 0.0 and not (math.isfinite(rtf) and rtf > 0.0 and self.block_ns / rtf < MAX_PERIOD_NS):
            raise ValueError(f"real_time_factor {rtf:g} gives no representable block period")
        return rtf

    def due_ns(self, k: int) -> int:
        if self.rtf == 0.0:
            return self._t0
        return self._t0 + round((k - self._k0) * self.block_ns / self.rtf)

    def is_due(self, k: int, now_ns: int) -> bool:
        return self.rtf == 0.0 or now_ns >= self.due_ns(k)

    def note_done(self, k: int, now_ns: int) -> None:
        """Block ``k`` was handed to the middleware at ``now_ns``."""
        if self.rtf == 0.0:
            return
        late = now_ns - self.due_ns(k)
        self.last_lateness_ns = late
        self.max_lateness_ns = max(self.max_lateness_ns, late)
        self._lateness.append(late)
        if late > self.tick_ns():
            self.overruns += 1

    def lag_ns(self, k_next: int, now_ns: int) -> int:
        """How far behind schedule the next block is (0 when on time or unpaced)."""
        if self.rtf == 0.0 or not self.anchored:
            return 0
        return max(0, now_ns - self.due_ns(k_next))

    def lateness_percentiles(self, q=(50.0, 99.0)) -> tuple[float, ...]:
        """Percentiles (ns) of the lateness of the last LATENESS_WINDOW paced blocks."""
        if not self._lateness:
            return tuple(0.0 for _ in q)
        return tuple(float(v) for v in np.percentile(np.fromiter(self._lateness, float), q))

    def reset_max(self) -> None:
        """Start a new window for ``max_lateness_ns`` (the percentile window slides on its own)."""
        self.max_lateness_ns = 0
