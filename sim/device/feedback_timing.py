"""How late the SIL device's Feedbacks leave, on the device's own clock.

A Feedback's *lateness* is the time from its slot on the firmware's absolute schedule (the
``next_feedback_t`` it was due at) to the moment the device queued its bytes for the host (after
the plant was brought to the sampling time and the sensors read): the wake-up's delay plus the
work done before the Feedback goes out. A Feedback is **late** when that exceeds
:data:`LATE_AFTER_S`. A skipped period (the loop preempted for more than one period) counts as
the one Feedback sent for it, late by the whole gap. Link latency and wire time
(``[device.faults]``, ``[device.wire]``) come after this point and are not lateness.
"""

from __future__ import annotations

import math

LATE_AFTER_S = 1e-3  # a Feedback queued more than this after its slot is late (one 1 kHz period)
BIN_S = 10e-6  # histogram bin of the percentiles
BINS = 2000  # 20 ms of bins; beyond them, the last bin (the maximum is kept exactly)


class FeedbackTiming:
    """Counts and a histogram of the Feedbacks' lateness (constant memory, O(1) per Feedback)."""

    def __init__(self, late_after_s: float = LATE_AFTER_S) -> None:
        self.late_after_s = late_after_s
        self.count = 0
        self.late = 0
        self.max_s = 0.0
        self._hist = [0] * BINS

    def add(self, lateness_s: float) -> None:
        lateness_s = max(0.0, lateness_s)
        self.count += 1
        if lateness_s > self.late_after_s:
            self.late += 1
        if lateness_s > self.max_s:
            self.max_s = lateness_s
        self._hist[min(BINS - 1, int(lateness_s / BIN_S))] += 1

    def share_after(self, seconds: float) -> float:
        """The share of Feedbacks later than ``seconds``, to the histogram's 10 us bins (beyond its
        20 ms: the share later than 20 ms); 0 before any Feedback."""
        if self.count == 0:
            return 0.0
        return sum(self._hist[min(BINS - 1, int(round(seconds / BIN_S))):]) / self.count

    def percentile_s(self, q: float) -> float:
        """The ``q``-th percentile (0..100), to the bin's upper edge (NaN before any Feedback)."""
        if self.count == 0:
            return math.nan
        rank = max(1, math.ceil(q / 100.0 * self.count))
        seen = 0
        for i, n in enumerate(self._hist):
            seen += n
            if seen >= rank:
                return self.max_s if i == BINS - 1 else min(self.max_s, (i + 1) * BIN_S)
        return self.max_s

    def as_dict(self) -> dict:
        """JSON-ready: ``feedbacks``, ``late``, ``late_share``, ``late_after_us``, ``p50_us``, ``p99_us``,
        ``max_us``, ``late_share_500us`` (NaN-free: None before any Feedback)."""
        def us(s: float) -> float | None:
            return None if math.isnan(s) else round(s * 1e6, 1)

        return {"feedbacks": self.count, "late": self.late,
                "late_share": self.late / self.count if self.count else 0.0,
                "late_after_us": round(self.late_after_s * 1e6, 1),
                "p50_us": us(self.percentile_s(50)), "p99_us": us(self.percentile_s(99)),
                "max_us": us(self.max_s) if self.count else None,
                "late_share_500us": self.share_after(500e-6)}
