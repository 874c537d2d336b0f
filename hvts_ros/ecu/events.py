"""The ECU's inbox of valve events: each held until the crank state that may use it, and handed
over by one rule in every hosting (EventInbox.due), so that lockstep runs are reproducible.

The rule, at the crank state of sim time t (previous: the one acted on before, None for the
first): the held events that seated two clock ticks or more before t are handed over (all of
them when t starts a new run, t < previous), in the order of their seating times, then valve
ids. In lockstep the crank sends t only once the ECU has every event of the plants'
integration up to the previous tick, and an event of the integration up to t seats less than
one tick before t: the events used at t are then the same in every run and hosting, whatever
the order of their arrival.
"""
from __future__ import annotations

import heapq
import math
from collections import deque

EVENTS_HELD = 64  # events held per valve until the crank state that may use them (a valve has 1 or 2)


_DROPPED = object()  # the event of a heap entry dropped for a newer one of its valve


class EventInbox:
    """The valve events held, with the counts of those refused and dropped: one heap over every
    valve, by seating time, then valve id, then arrival (a crank state takes what is due
    without a look at the valves that hold nothing due), and per valve its entries in the order
    they came (the oldest is the one dropped: an entry dropped stays in the heap, marked, until
    it is due or the heap is rebuilt)."""

    def __init__(self, valve_ids):
        self._queues: dict[str, deque] = {vid: deque() for vid in valve_ids}  # per valve, as they came
        self._heap: list = []   # [seating time [s], valve id, arrival number, event or _DROPPED]
        self._arrivals = 0
        self.refused = 0   # events with a time that is not finite, or far after the clock
        self.dropped = 0   # events held longest, dropped for newer ones (EVENTS_HELD)

    @property
    def held(self) -> dict[str, deque]:
        """valve id -> the events it holds, in the order they came."""
        return {vid: deque(entry[3] for entry in q) for vid, q in self._queues.items()}

    def hold(self, e, last_clock: float, max_step: float) -> bool:
        """Hold a valve event. Refused (False, counted as refused) for a valve not held here, a
        seating time that is not finite or more than max_step [s] after last_clock, the newest
        crank state's time (no plant has integrated that far), so that no event is held for good;
        at most EVENTS_HELD per valve are held, the oldest dropped for a newer one."""
        vid = getattr(e, 'valve_id', None)
        q = self._queues.get(vid) if isinstance(vid, str) else None
        t = getattr(e, 'seating_time', math.nan)
        if q is None or not isinstance(t, (int, float)) or not math.isfinite(t) or (
                math.isfinite(last_clock) and t > last_clock + max_step):
            self.refused += 1
            return False
        if len(q) >= EVENTS_HELD:
            q.popleft()[3] = _DROPPED
            self.dropped += 1
            if len(self._heap) > 2 * sum(map(len, self._queues.values())) + 64:  # (the dropped out: bounded)
                self._heap = [x for x in self._heap if x[3] is not _DROPPED]
                heapq.heapify(self._heap)
        self._arrivals += 1
        entry = [t, vid, self._arrivals, e]
        q.append(entry)
        heapq.heappush(self._heap, entry)
        return True

    def due(self, t: float, previous: float | None, tick: float) -> list:
        """The events handed over at the crank state of sim time t by the rule of the module
        docstring (tick: the crank's [s], inf while not known), taken out of the inbox."""
        if not self._heap:
            return []
        tick = tick if math.isfinite(tick) else 0.0
        new_run = previous is not None and t < previous
        return self.take(math.inf if new_run else t - 2.0 * tick + 1e-12)

    def take(self, cut: float) -> list:
        """The events held that seated at or before sim time `cut`, in the order of their seating
        times (then valve ids, then their arrival), taken out of the inbox."""
        h, ready = self._heap, []
        while h and h[0][0] <= cut:
            entry = heapq.heappop(h)
            e = entry[3]
            if e is _DROPPED:
                continue
            q = self._queues[entry[1]]
            if q[0] is entry:  # (a valve's events seat in the order they came, but for a stray's)
                q.popleft()
            else:
                q.remove(entry)
            ready.append(e)
        return ready
