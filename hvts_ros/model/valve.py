"""Python façade over the compiled core: one valve (``Valve``) or many (``ValveBank``).

Both keep the plant on the global grid t_k = k dt and take solenoid commands as
(execution_time, command) pairs, applied exactly at their times. Used by the
offline simulation, the figures and the plant node alike.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from .equations import N_STATE, U_CLOSE, U_HOLD, U_OPEN, pack, rest_state
from .integrator import (EVENT_FIELDS, N_EVENT_FIELDS, N_SAMPLE_COLS, STATUS_OK, STATUS_TEXT,
                         advance, advance_many, new_monitor)
from .params import ValveParams

COMMAND_U = {'hold': U_HOLD, 'open': U_OPEN, 'close': U_CLOSE}


class IntegrationError(RuntimeError):
    """The numerical guard stopped the integration (diverged or unphysical state)."""

    def __init__(self, status: int, t: float, state: np.ndarray):
        self.status = status
        self.t = t
        self.state = state.copy()
        super().__init__(f'{STATUS_TEXT.get(status, status)} at t = {t:.6g} s')


@dataclass
class Advance:
    """What one advance produced."""
    samples: np.ndarray      # (n, 8) SAMPLE_COLUMNS
    events: list             # dicts of EVENT_FIELDS
    rk4_steps: int
    commands_applied: int
    status: int


class Valve:
    """One valve plant on the grid t_k = k dt, starting at rest (CLOSE held) at t = t0."""

    def __init__(self, params: ValveParams | None = None, t0: float = 0.0, decimation: int = 1,
                 state: np.ndarray | None = None, validate: bool = True):
        self.params = params or ValveParams()
        if validate:
            self.params.validate()
        if decimation < 1:
            raise ValueError(f'decimation = {decimation} is invalid: allowed integers >= 1')
        self.pv = pack(self.params)
        self.dt = self.params.dt
        self.k = int(round(t0 / self.dt))
        self.decimation = int(decimation)
        self.state = rest_state(self.params) if state is None else np.array(state, float)
        self.monitor = new_monitor(self.state)
        self._cmd_t: list[float] = []
        self._cmd_u: list[float] = []
        self.f_ext = self.params.external_force
        self.result = np.zeros(6, np.int64)

    @property
    def t(self) -> float:
        return self.k * self.dt

    def set_params(self, params: ValveParams) -> None:
        """Change the parameters mid-run; the state carries over. dt cannot change (grid)."""
        params.validate()
        if params.dt != self.dt:
            raise ValueError(f"parameter 'dt' = {params.dt} is invalid: allowed only {self.dt} s "
                             'at run time (the sample grid is fixed at start)')
        self.params = params
        self.pv = pack(params)
        self.f_ext = params.external_force

    def command(self, execution_time: float, command: float | str) -> None:
        """Queue a solenoid command (OPEN +1, CLOSE -1, HOLD 0 or the names) at its time."""
        u = COMMAND_U[command] if isinstance(command, str) else float(command)
        if not math.isfinite(execution_time):
            raise ValueError(f'execution_time = {execution_time} is invalid: allowed finite times')
        i = bisect.bisect_right(self._cmd_t, execution_time)
        self._cmd_t.insert(i, float(execution_time))
        self._cmd_u.insert(i, u)

    def advance_to(self, t_end: float, raise_on_error: bool = True) -> Advance:
        """Integrate up to the last grid point at or before t_end."""
        k_end = int(math.floor(t_end / self.dt + 1e-9))
        return self.advance_steps(max(0, k_end - self.k), raise_on_error)

    def advance_steps(self, n: int, raise_on_error: bool = True) -> Advance:
        t_end = (self.k + n) * self.dt
        n_cmd = bisect.bisect_right(self._cmd_t, t_end)
        cmd_t = np.array(self._cmd_t[:max(n_cmd, 1)] or [np.inf])
        cmd_u = np.array(self._cmd_u[:max(n_cmd, 1)] or [0.0])
        n_samples = (self.k + n) // self.decimation - self.k // self.decimation
        samples = np.empty((max(n_samples, 0), N_SAMPLE_COLS))
        events = np.empty((8 + int(n * self.dt / 1e-3), N_EVENT_FIELDS))
        r = self.result
        advance(self.state, self.k, n, self.dt, self.pv, self.f_ext, cmd_t, cmd_u, n_cmd,
                self.decimation, self.params.timing_lift_threshold, samples, self.monitor,
                events, r)
        self.k += int(r[0])
        applied = int(r[3])
        del self._cmd_t[:applied]
        del self._cmd_u[:applied]
        out = Advance(samples[:r[1]], [dict(zip(EVENT_FIELDS, map(float, e)))
                                        for e in events[:r[2]]], int(r[4]), applied, int(r[5]))
        if out.status != STATUS_OK and raise_on_error:
            raise IntegrationError(out.status, self.t, self.state)
        return out

    def reset(self, state: np.ndarray | None = None) -> None:
        """Replace the state (default: at rest on the seat, CLOSE held) and restart the event
        monitor from it; every queued command is dropped and the time t is kept (a plant's
        safe state)."""
        self.state[:] = rest_state(self.params) if state is None else np.asarray(state, float)
        self.monitor[:] = new_monitor(self.state)
        self.clear_commands()

    def clear_commands(self) -> None:
        """Drop every queued solenoid command."""
        self._cmd_t.clear()
        self._cmd_u.clear()

    def jump_to(self, t: float) -> None:
        """Move to the last grid point at or before t [s] without integrating; the state is
        kept (a plant joining a running clock at rest)."""
        self.k = int(math.floor(t / self.dt + 1e-9))

    @property
    def queued_commands(self) -> int:
        """Solenoid commands queued and not yet applied."""
        return len(self._cmd_t)


def warm_up(params: ValveParams | None = None) -> None:
    """Load (or compile) the numba kernels now, on a throwaway valve, so that the first
    real clock tick of a plant is not delayed by seconds of JIT loading."""
    Valve(params, validate=False).advance_steps(2)


class ValveBank:
    """Many valves (or parameter sets) advanced together on all cores (advance_many)."""

    def __init__(self, params_list: list[ValveParams], decimation: int = 1, max_commands: int = 16):
        if not params_list:
            raise ValueError('params_list is empty: allowed at least one ValveParams')
        dts = {p.dt for p in params_list}
        if len(dts) != 1:
            raise ValueError(f'dt = {sorted(dts)} is invalid: a bank needs one common dt')
        for p in params_list:
            p.validate()
        self.params = list(params_list)
        self.dt = dts.pop()
        self.n = len(params_list)
        self.pvs = np.stack([pack(p) for p in params_list])
        self.states = np.stack([rest_state(p) for p in params_list])
        self.mons = np.stack([new_monitor(s) for s in self.states])
        self.f_ext = np.array([p.external_force for p in params_list])
        self.thr = params_list[0].timing_lift_threshold
        self.decimation = decimation
        self.k = 0
        self.cmd_t = np.full((self.n, max_commands), np.inf)
        self.cmd_u = np.zeros((self.n, max_commands))
        self.n_cmd = np.zeros(self.n, np.int64)
        self.results = np.zeros((self.n, 6), np.int64)

    def command(self, i: int, execution_time: float, command: float | str) -> None:
        u = COMMAND_U[command] if isinstance(command, str) else float(command)
        j = int(self.n_cmd[i])
        if j >= self.cmd_t.shape[1]:
            raise ValueError(f'too many queued commands for valve {i}: allowed {self.cmd_t.shape[1]}')
        self.cmd_t[i, j] = execution_time
        self.cmd_u[i, j] = u
        order = np.argsort(self.cmd_t[i, :j + 1], kind='stable')
        self.cmd_t[i, :j + 1] = self.cmd_t[i, order]
        self.cmd_u[i, :j + 1] = self.cmd_u[i, order]
        self.n_cmd[i] = j + 1

    def advance_steps(self, n: int):
        """Advance every valve n steps; returns (samples (n_valves, S, 8), events list per valve)."""
        n_samples = (self.k + n) // self.decimation - self.k // self.decimation
        samples = np.empty((self.n, max(n_samples, 0), N_SAMPLE_COLS))
        events = np.empty((self.n, 8 + int(n * self.dt / 1e-3), N_EVENT_FIELDS))
        advance_many(self.states, self.k, n, self.dt, self.pvs, self.f_ext, self.cmd_t, self.cmd_u,
                     self.n_cmd, self.decimation, self.thr, samples, self.mons, events, self.results)
        bad = np.nonzero(self.results[:, 5] != STATUS_OK)[0]
        if len(bad):
            i = int(bad[0])
            raise IntegrationError(int(self.results[i, 5]), (self.k + self.results[i, 0]) * self.dt,
                                   self.states[i])
        for i in range(self.n):
            a = int(self.results[i, 3])
            if a:
                m = int(self.n_cmd[i])
                self.cmd_t[i, :m - a] = self.cmd_t[i, a:m]
                self.cmd_u[i, :m - a] = self.cmd_u[i, a:m]
                self.cmd_t[i, m - a:] = np.inf
                self.n_cmd[i] = m - a
        self.k += n
        evs = [[dict(zip(EVENT_FIELDS, map(float, e))) for e in events[i, :self.results[i, 2]]]
               for i in range(self.n)]
        return samples, evs
