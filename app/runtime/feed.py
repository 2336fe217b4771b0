"""Fan-out of run events to listeners in other threads: one bounded queue per subscriber, drop-oldest.

The run manager's monitor thread publishes each event (a JSON-ready dict) to every subscription; a
listener that falls behind loses its oldest events, never blocks the publisher, and sees how many it
lost in `Subscription.dropped`. Each event gets a sequence number `seq` (1, 2, ...) across all
subscribers, so a listener can tell what it missed.
"""

import collections
import threading


class Subscription:
    """One listener's queue of events (thread-safe)."""

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"subscription size {maxsize} is below the minimum of 1")
        self._events: collections.deque = collections.deque(maxlen=maxsize)
        self._lock = threading.Lock()
        self.dropped = 0
        """Events lost because the queue was full."""

    def put(self, event: dict) -> None:
        with self._lock:
            if len(self._events) == self._events.maxlen:
                self.dropped += 1
            self._events.append(event)

    def drain(self) -> list[dict]:
        """Every queued event, oldest first (empty if none); never blocks."""
        with self._lock:
            events = list(self._events)
            self._events.clear()
        return events


class EventFeed:
    """Publish events to every current subscription."""

    def __init__(self) -> None:
        self._subscriptions: set[Subscription] = set()
        self._lock = threading.Lock()
        self._seq = 0

    def subscribe(self, maxsize: int = 1000) -> Subscription:
        subscription = Subscription(maxsize)
        with self._lock:
            self._subscriptions.add(subscription)
        return subscription

    def unsubscribe(self, subscription: Subscription) -> None:
        with self._lock:
            self._subscriptions.discard(subscription)

    def publish(self, event: dict) -> None:
        """Number the event and queue it for every subscriber."""
        with self._lock:
            self._seq += 1
            numbered = {**event, "seq": self._seq}
            targets = tuple(self._subscriptions)
        for subscription in targets:
            subscription.put(numbered)
