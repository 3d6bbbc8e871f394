"""What waits to be published, and the telemetry rate limit (sans-IO: no broker, no clock).

Two bounded lanes. The *reliable* lane (events, acks, status; QoS 1) is always sent first and
is never trimmed to make room for telemetry. The *telemetry* lane (QoS 0) holds whole fleet
snapshots whose per-vehicle JSON is made only when it is sent; past its limit the oldest
messages are dropped, so after a slow spell the newest state goes out first.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from .payloads import TelemetryBatch

__all__ = ["Outbox", "Outgoing", "RateLimiter"]


@dataclass(slots=True)
class Outgoing:
    """One message for the broker; ``done`` (if set) resolves once the broker has it."""

    topic: str
    payload: bytes
    qos: int = 0
    retain: bool = False
    done: asyncio.Future[None] | None = None


class Outbox:
    """The two publish lanes; :meth:`pop` yields reliable messages first.

    Parameters
    ----------
    telemetry_limit : int
        Most telemetry messages held (a snapshot of N vehicles counts N).
    reliable_limit : int
        Most reliable messages held; beyond it the oldest one is dropped (and counted).
    telemetry_topic : callable(int) -> str
        Topic of vehicle ``uav``'s telemetry.
    """

    def __init__(self, telemetry_limit: int, reliable_limit: int,
                 telemetry_topic: Callable[[int], str]) -> None:
        self.telemetry_limit = telemetry_limit
        self.reliable_limit = reliable_limit
        self._topic = telemetry_topic
        self._reliable: deque[Outgoing] = deque()
        self._telemetry: deque[TelemetryBatch | Outgoing] = deque()
        self._telemetry_count = 0
        self.dropped_telemetry = 0
        self.dropped_reliable = 0

    def __len__(self) -> int:
        return len(self._reliable) + self._telemetry_count

    @property
    def reliable_pending(self) -> int:
        return len(self._reliable)

    @property
    def telemetry_pending(self) -> int:
        return self._telemetry_count

    def put_reliable(self, msg: Outgoing) -> None:
        self._reliable.append(msg)
        while len(self._reliable) > self.reliable_limit:
            old = self._reliable.popleft()
            self.dropped_reliable += 1
            if old.done is not None and not old.done.done():
                old.done.cancel()

    def retry_reliable(self, msg: Outgoing) -> None:
        """Put back a reliable message whose publish failed (it goes out first on reconnect)."""
        self._reliable.appendleft(msg)

    def put_telemetry(self, item: TelemetryBatch | Outgoing) -> None:
        """Queue a fleet snapshot or one message (swarm state); drop the oldest beyond the limit."""
        self._telemetry.append(item)
        self._telemetry_count += len(item) if isinstance(item, TelemetryBatch) else 1
        excess = self._telemetry_count - self.telemetry_limit
        while excess > 0:
            old = self._telemetry[0]
            if isinstance(old, TelemetryBatch):
                k = min(excess, len(old))
                old.start += k  # drop its first k vehicles without making their JSON
                if len(old) == 0:
                    self._telemetry.popleft()
            else:
                k = 1
                self._telemetry.popleft()
            excess -= k
            self._telemetry_count -= k
            self.dropped_telemetry += k

    def pop(self) -> Outgoing | None:
        """The next message to publish, or None when both lanes are empty."""
        if self._reliable:
            return self._reliable.popleft()
        while self._telemetry:
            head = self._telemetry[0]
            if isinstance(head, Outgoing):
                self._telemetry.popleft()
                self._telemetry_count -= 1
                return head
            if len(head) == 0:
                self._telemetry.popleft()
                continue
            uav, payload = head.pop()
            self._telemetry_count -= 1
            if len(head) == 0:
                self._telemetry.popleft()
            return Outgoing(self._topic(uav), payload)
        return None

    def clear_telemetry(self) -> int:
        """Drop all queued telemetry (counted as dropped); returns how many messages."""
        n = self._telemetry_count
        self._telemetry.clear()
        self._telemetry_count = 0
        self.dropped_telemetry += n
        return n


class RateLimiter:
    """Lets one call through per period on average, on a caller-supplied clock.

    ``due(now_s)`` keeps a fixed schedule (``next += period``) so a 20 Hz loop asking for 2 Hz
    gets 2 Hz on average despite tick jitter; after a long gap it restarts from ``now_s``.
    """

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"RateLimiter: rate_hz must be > 0, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self._next = -math.inf

    def due(self, now_s: float) -> bool:
        if now_s < self._next:
            return False
        self._next += self.period_s
        if self._next <= now_s:
            self._next = now_s + self.period_s
        return True
