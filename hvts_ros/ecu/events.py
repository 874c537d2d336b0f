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


class EventInbox:
    """The valve events held (one heap over every valve, by seating time, then valve id, then
    arrival: a crank state takes what is due without a look at the valves that hold nothing
    due), with the counts of those refused and dropped."""

    def __init__(self, valve_ids):
        self._count: dict[str, int] = dict.fromkeys(valve_ids, 0)  # events held per valve
        self._heap: list = []   # (seating time [s], valve id, arrival number, event)
        self._arrivals = 0
        self.refused = 0   # events with a time that is not finite, or far after the clock
        self.dropped = 0   # events held longest, dropped for newer ones (EVENTS_HELD)

    @property
    def held(self) -> dict[str, deque]:
        """valve id -> the events it holds, in the order they came."""
        out = {vid: [] for vid in self._count}
        for _, vid, n, e in self._heap:
            out[vid].append((n, e))
        return {vid: deque(e for _, e in sorted(q, key=lambda x: x[0])) for vid, q in out.items()}

    def hold(self, e, last_clock: float, max_step: float) -> bool:
        """Hold a valve event. Refused (False, counted as refused) for a valve not held here, a
        seating time that is not finite or more than max_step [s] after last_clock, the newest
        crank state's time (no plant has integrated that far), so that no event is held for good;
        at most EVENTS_HELD per valve are held, the oldest dropped for a newer one."""
        vid = getattr(e, 'valve_id', None)
        held = self._count.get(vid) if isinstance(vid, str) else None
        t = getattr(e, 'seating_time', math.nan)
        if held is None or not isinstance(t, (int, float)) or not math.isfinite(t) or (
                math.isfinite(last_clock) and t > last_clock + max_step):
            self.refused += 1
            return False
        if held >= EVENTS_HELD:  # (rare: a clock that stopped; the oldest of the valve out)
            h = self._heap
            oldest = min((i for i, x in enumerate(h) if x[1] == vid), key=lambda i: h[i][2])
            h[oldest] = h[-1]
            h.pop()
            heapq.heapify(h)
            self.dropped += 1
            held -= 1
        self._count[vid] = held + 1
        self._arrivals += 1
        heapq.heappush(self._heap, (t, vid, self._arrivals, e))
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
        h, count, ready = self._heap, self._count, []
        while h and h[0][0] <= cut:
            _, vid, _, e = heapq.heappop(h)
            count[vid] -= 1
            ready.append(e)
        return ready
