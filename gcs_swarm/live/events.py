"""The runner's event bus: one place events are published, every consumer a subscriber.

The runner publishes each :class:`~gcs_swarm.flight.LiveEvent` once (:meth:`EventBus.publish`);
the bus keeps the flight's record (:attr:`EventBus.record`, the runner's ``events``: the last
10,000) and hands each event, in order, to the callbacks subscribed (:meth:`EventBus.subscribe`:
the status printer, the flight log's summary) and to the bounded queues of the consumers that
take them on their own schedule (:meth:`EventBus.queue`: the MQTT link, the web view, drained
on their tick). A queue opened late starts with the record, so a consumer bound after the first
events (``fleet_ready`` before the MQTT link's first tick) misses none of them.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from ..flight import LiveEvent

__all__ = ["RECORD_LEN", "EventBus", "EventInbox", "EventQueue", "KindLog"]

#: events the record keeps (and a queue holds before its oldest are dropped)
RECORD_LEN = 10000


class EventQueue:
    """One consumer's events not yet taken, at most ``maxlen`` (the oldest dropped first, counted
    in :attr:`dropped`)."""

    def __init__(self, maxlen: int = RECORD_LEN) -> None:
        self._items: deque[LiveEvent] = deque(maxlen=maxlen)
        self.dropped = 0

    def put(self, ev: LiveEvent) -> None:
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(ev)

    def drain(self) -> list[LiveEvent]:
        """The events since the last drain, oldest first."""
        out = list(self._items)
        self._items.clear()
        return out

    def __len__(self) -> int:
        return len(self._items)


class KindLog:
    """A subscriber keeping the events of some kinds, all of them (what the flight log's summary
    lists: ``cannot_follow``)."""

    def __init__(self, *kinds: str) -> None:
        self.kinds = frozenset(kinds)
        self.events: list[LiveEvent] = []

    def __call__(self, ev: LiveEvent) -> None:
        if ev.kind in self.kinds:
            self.events.append(ev)


class EventBus:
    """Publish events once; the record, the callbacks and the queues each get every one, in order."""

    def __init__(self, record_len: int = RECORD_LEN) -> None:
        #: the flight's events so far (the last ``record_len``), oldest first
        self.record: deque[LiveEvent] = deque(maxlen=record_len)
        self._callbacks: list[Callable[[LiveEvent], None]] = []
        self._queues: list[EventQueue] = []

    def publish(self, ev: LiveEvent) -> None:
        """Hand ``ev`` to the record, then to every callback (in the order subscribed), then to
        every queue."""
        self.record.append(ev)
        for cb in self._callbacks:
            cb(ev)
        for q in self._queues:
            q.put(ev)

    def subscribe(self, callback: Callable[[LiveEvent], None]) -> Callable[[], None]:
        """Call ``callback(ev)`` for every event published from now on; returns the unsubscribe."""
        self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback) if callback in self._callbacks else None

    def queue(self, maxlen: int = RECORD_LEN, *, replay: bool = True) -> EventQueue:
        """A bounded queue of the events published from now on (``replay``: and first those of the
        record), for a consumer that drains them on its own schedule."""
        q = EventQueue(maxlen)
        if replay:
            for ev in self.record:
                q.put(ev)
        self._queues.append(q)
        return q

    def unsubscribe_queue(self, q: EventQueue) -> None:
        """Stop filling ``q``."""
        if q in self._queues:
            self._queues.remove(q)


class EventInbox:
    """A consumer's queue on the bus of the runner it serves: opened on the first
    :meth:`drain` (starting with the record), re-opened when the runner's bus is another."""

    def __init__(self) -> None:
        self._bus: EventBus | None = None
        self._queue: EventQueue | None = None

    def drain(self, bus: EventBus) -> list[LiveEvent]:
        """The events of ``bus`` this consumer has not taken yet, oldest first."""
        if self._bus is not bus or self._queue is None:
            if self._bus is not None and self._queue is not None:
                self._bus.unsubscribe_queue(self._queue)
            self._bus, self._queue = bus, bus.queue()
        return self._queue.drain()
