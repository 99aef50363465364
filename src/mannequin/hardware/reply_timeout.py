"""Reply timeout of a serial link from its measured latency (RFC 6298's estimator).

A board answers in about a millisecond on an idle host and in tens of milliseconds on a
loaded one; a fixed timeout either waits too long for a lost reply or calls a slow one
lost. The link therefore times an attempt out after

    RTO = clamp(SRTT + max(G, K * RTTVAR), min_s, max_s)

with the smoothed latency SRTT and its mean deviation RTTVAR updated from every reply R
(RFC 6298 section 2: first R: SRTT = R, RTTVAR = R / 2; then
RTTVAR <- (1 - beta) RTTVAR + beta |SRTT - R|, SRTT <- (1 - alpha) SRTT + alpha R, with
alpha = 1/8, beta = 1/4, K = 4; G the clock granularity). Only replies to a first attempt
are samples (Karn's rule: a reply after a retry cannot tell which attempt it answers).
Before the first sample RTO = ``min_s`` (the configured ``timeout_s``). An attempt that
expires doubles RTO (up to ``max_s``) until the next sample (RFC 6298 5.5-5.7): without it a
board that became slower than the timeout would never be timed again.
"""

from __future__ import annotations

import math
import threading

ALPHA = 1.0 / 8.0
BETA = 1.0 / 4.0
K = 4.0


class ReplyTimeout:
    """Per-attempt reply timeout [s] from reply latencies [s] (thread-safe)."""

    def __init__(self, min_s: float, max_s: float, granularity_s: float = 1e-3) -> None:
        if not (math.isfinite(min_s) and math.isfinite(max_s) and 0 < min_s <= max_s):
            raise ValueError(f"need 0 < min_s <= max_s (finite), got {min_s}, {max_s}")
        if not (math.isfinite(granularity_s) and granularity_s >= 0):
            raise ValueError(f"granularity_s must be finite and >= 0, got {granularity_s}")
        self.min_s, self.max_s, self.granularity_s = float(min_s), float(max_s), float(granularity_s)
        self.srtt_s: float | None = None
        self.rttvar_s = 0.0
        self._rto_s = self.min_s
        self._lock = threading.Lock()

    def sample(self, latency_s: float) -> None:
        """One reply's latency (a first attempt's; Karn's rule is the caller's)."""
        r = float(latency_s)
        if not (math.isfinite(r) and r >= 0):
            return
        with self._lock:
            if self.srtt_s is None:
                self.srtt_s, self.rttvar_s = r, r / 2.0
            else:
                self.rttvar_s = (1.0 - BETA) * self.rttvar_s + BETA * abs(self.srtt_s - r)
                self.srtt_s = (1.0 - ALPHA) * self.srtt_s + ALPHA * r
            rto = self.srtt_s + max(self.granularity_s, K * self.rttvar_s)
            self._rto_s = min(self.max_s, max(self.min_s, rto))

    def expired(self) -> None:
        """An attempt got no reply within the timeout: double it (up to ``max_s``)."""
        with self._lock:
            self._rto_s = min(self.max_s, 2.0 * self._rto_s)

    @property
    def seconds(self) -> float:
        """The timeout of the next attempt [s]."""
        with self._lock:
            return self._rto_s
