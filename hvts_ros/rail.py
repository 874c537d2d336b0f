"""The shared supply rail of a plant process, without ROS: its RailBank and its samples in
batches for RailState messages.

A plant process (plant_container, or the harness in-process) that hosts the valves of one rail
gives each plant the rail's bank (``bank_for``), so that the plants' valves and the rail are
integrated together (model.valve.RailBank); after each clock tick it publishes the rail's
samples (``take_batch``). Which valves share a rail is the engine's description (the bench's
``--rail``): the valves of a rail must share a process, since they are one ODE.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .model.integrator import CR_E_PUMP, CR_E_RELIEF, CR_P, CR_Q_PUMP, CR_Q_RELIEF, CR_T
from .model.params import ParameterError, RailParams
from .parameters import DEFAULT_RAIL_ID
from .model.valve import RailBank, warm_up

# RailState's sample arrays and the integrator's rail column of each
RAIL_COLUMN = {'time': CR_T, 'rail_pressure': CR_P, 'pump_flow': CR_Q_PUMP,
               'relief_flow': CR_Q_RELIEF, 'pump_energy': CR_E_PUMP, 'relief_energy': CR_E_RELIEF}


@dataclass
class RailBatch:
    """Samples for one RailState message."""
    rail_id: str
    valve_ids: list
    first_sample: int
    sample_period: float       # [s]
    samples: np.ndarray        # (n, integrator.N_RAIL_COLS)

    @property
    def stamp(self) -> float:
        return float(self.samples[-1, CR_T])


@dataclass
class RailCore:
    """One rail: its parameters, its bank (made with the first plant's dt) and its batches."""
    rail_id: str = DEFAULT_RAIL_ID
    params: RailParams = field(default_factory=RailParams)
    sample_decimation: int = 10      # every n-th grid point published, as the plants do [1]
    publish_period: float = 0.0      # sim time between RailState batches [s]; 0: after every step (see RailPublisher)
    bank: RailBank | None = None
    valve_ids: list = field(default_factory=list)
    samples_published: int = 0
    min_pressure: float = math.inf   # lowest rail pressure so far [Pa]
    on_step: object = None           # called after each step of the rail (publish its batch)
    _pending: list = field(default_factory=list, repr=False)  # decimated rows not yet in a batch
    _next_publish: float = -math.inf  # sim time from which the pending rows go out [s]
    _last_t: float = -math.inf  # time of the newest row taken from the bank [s]

    def __post_init__(self):
        if not (isinstance(self.publish_period, (int, float)) and 0.0 <= self.publish_period <= 1.0):
            raise ParameterError('rail publish_period', self.publish_period, '[0, 1] s (0: a batch after every step)')
        if not isinstance(self.rail_id, str) or not self.rail_id.isidentifier():
            raise ParameterError('rail_id', self.rail_id, 'a ROS name token (letters, digits, _)')
        self.params.validate()

    def bank_for(self, dt: float) -> RailBank:
        """The rail's bank; its valves' dt is the first plant's (RailBank.member checks the others)."""
        if self.bank is None:
            warm_up(rail=self.params)  # the rail kernel loaded before the first clock tick
            self.bank = RailBank(self.params, dt)
            self.bank.rail_decimation = self.sample_decimation
            self.bank.after_step = lambda: self.on_step() if self.on_step is not None else None
        return self.bank

    def take_batch(self, flush: bool = False) -> RailBatch | None:
        """The rail samples since the last batch at the sample decimation, once they reach
        publish_period of sim time past the last batch (or at once with flush, at shut-down):
        None while they do not. A batch is one run: rows from before the clock went back (a new
        run) go out at once, before the new run's. min_pressure is taken over the samples the
        bank kept (every grid point that a valve's or the rail's decimation keeps)."""
        if self.bank is None:
            return None
        step = self.bank.rail_rows_step
        rows = self.bank.take_rail_samples()
        if len(rows):
            self.min_pressure = min(self.min_pressure, float(rows[:, CR_P].min()))
            if step % self.sample_decimation:  # (rows finer than the batches': a valve samples faster)
                k = np.round(rows[:, CR_T] / self.bank.dt).astype(np.int64)
                rows = rows[k % self.sample_decimation == 0]
        if len(rows):
            if rows[0, CR_T] <= self._last_t:  # the clock went back: a new run
                out = self._batch()
                self._pending = [rows]
                self._next_publish = self._start(rows) + self.publish_period
                self._last_t = float(rows[-1, CR_T])
                if out is not None:
                    return out
            else:
                if not math.isfinite(self._next_publish):
                    self._next_publish = self._start(rows) + self.publish_period
                self._pending.append(rows)
                self._last_t = float(rows[-1, CR_T])
        if not self._pending or (not flush and self._pending[-1][-1, CR_T] < self._next_publish - 1e-12):
            return None
        t_last = float(self._pending[-1][-1, CR_T])
        if self.publish_period > 0.0:
            self._next_publish += self.publish_period * (math.floor((t_last - self._next_publish) / self.publish_period
                                                                    + 1e-9) + 1)
        return self._batch()

    def _start(self, rows) -> float:
        """The time the rows' run starts from: one kept sample before its first [s]."""
        return float(rows[0, CR_T]) - self.bank.dt * self.sample_decimation

    def _batch(self) -> RailBatch | None:
        if not self._pending:
            return None
        rows = np.concatenate(self._pending) if len(self._pending) > 1 else self._pending[0]
        self._pending = []
        b = RailBatch(self.rail_id, list(self.valve_ids), self.samples_published,
                      self.bank.dt * self.sample_decimation, rows)
        self.samples_published += len(rows)
        return b
