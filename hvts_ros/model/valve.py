"""Python façade over the compiled core: one valve (``Valve``) or many (``ValveBank``).

Both keep the plant on the global grid t_k = k dt and take solenoid commands as
(execution_time, command) pairs, applied exactly at their times. Used by the
offline simulation, the figures and the plant node alike.
"""
from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .equations import (CM_ACCEL, CM_ANGLE, CM_ON, CM_SPEED, CM_T0, G_AREA, G_PHASE, G_PPORT, N_CM, N_GAS,
                        N_PARAMS, N_RAIL, N_STATE, NB, P_GS, R_P, R_Q_PUMP, U_CLOSE, U_HOLD, U_OPEN, pack,
                        pack_rail, pad_trace, pump_demand, rail_flows, rest_state)
from .integrator import (EVENT_FIELDS, N_EVENT_FIELDS, N_MONITOR, N_RESULT, N_SAMPLE_COLS,
                         R_APPLIED, R_DONE, R_EVENTS, R_RK4, R_SAMPLES, R_STATUS, STATUS_IDLE,
                         N_RAIL_COLS, STATUS_OK, STATUS_TEXT, Bank, Call, Rail, advance_bank, advance_rail,
                         new_monitor)
from .params import ParameterError, RailParams, ValveParams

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


class Loads:
    """The gas loads of a block of valves (equations.stage_forces): per valve head area, port
    pressure and cylinder phase (GL), the crank's motion over the next kernel call (CR) and the
    cylinder pressure trace (periodic over the 720 deg cycle; model.cylinder), kept as TAB padded
    with its wrapped neighbours (equations.pad_trace), as the kernel reads it."""

    def __init__(self):
        self.GL = np.zeros((N_GAS, NB))
        self.CR = np.zeros(N_CM)
        self.TAB = pad_trace(np.zeros(4))

    def crank_changes(self, t0: float, angle: float, speed: float, accel: float) -> bool:
        new = (float(t0), float(angle), float(speed), float(accel))
        return tuple(self.CR[[CM_T0, CM_ANGLE, CM_SPEED, CM_ACCEL]]) != new

    def set_crank(self, t0: float, angle: float, speed: float, accel: float) -> None:
        self.CR[[CM_T0, CM_ANGLE, CM_SPEED, CM_ACCEL]] = (t0, angle, speed, accel)

    def set_trace(self, table) -> None:
        table = np.ascontiguousarray(table, float)
        if table.ndim != 1 or len(table) < 4 or not np.isfinite(table).all():
            raise ParameterError('cylinder pressure trace', f'{table.shape} values', 'at least 4 finite values')
        self.TAB = pad_trace(table)

    def set_valve(self, column: int, area: float, port_pressure: float, phase: float) -> None:
        self.GL[[G_AREA, G_PPORT, G_PHASE], column] = (area, port_pressure, phase)
        self.CR[CM_ON] = 1.0 if self.GL[G_AREA].any() else 0.0


def _bank(block) -> Bank:
    """The kernel's arrays of a block of valves (a Valve, a ValveBank, a SharedBank or a RailBank:
    S, P, FE, mons, results and its Loads), as the kernel's entry points take them."""
    L = block.loads
    return Bank(S=block.S, P=block.P, FE=block.FE, GL=L.GL, TAB=L.TAB, CR=L.CR, mons=block.mons,
                results=block.results)


class _ValveColumn:
    """The Valve API over column `column` of a structure-of-arrays block (S (N_STATE, NB),
    P (N_PARAMS, NB), FE (NB), mons (rows, N_MONITOR)): commands, parameters, reset, jumps.
    Valve owns a block of its own (column 0); BankValve is a column of a SharedBank's block.
    _touch() runs before anything reads or changes the column (BankValve: roll a provisional
    share back); _before_command(t) before a command for time t is queued."""

    def _init_column(self, S, P, FE, mons, column: int, params: ValveParams, dt: float, t0: float,
                     decimation: int, validate: bool, loads: 'Loads') -> None:
        if validate:
            params.validate()
        if isinstance(decimation, bool) or not isinstance(decimation, (int, np.integer)) \
                or decimation < 1:
            raise ParameterError('decimation', decimation, 'integers >= 1')
        self.S, self.P, self.FE, self.mons, self.column = S, P, FE, mons, column
        self.loads = loads
        self.params = params
        self.dt = dt
        self.k = int(round(t0 / dt))
        self.decimation = int(decimation)
        self._cmd_t: list[float] = []
        self._cmd_u: list[float] = []
        P[:, column] = pack(params)
        FE[column] = params.external_force

    def _touch(self) -> None:
        pass

    def _before_command(self, execution_time: float) -> None:
        pass

    @property
    def state(self) -> np.ndarray:
        """The state vector (N_STATE, equations.S_*), a view: item assignment changes it."""
        self._touch()
        return self.S[:, self.column]

    @property
    def monitor(self) -> np.ndarray:
        """The event monitor (integrator.M_*), a view."""
        self._touch()
        return self.mons[self.column]

    @property
    def pv(self) -> np.ndarray:
        """The packed parameters (equations.P_*), a view."""
        self._touch()
        return self.P[:, self.column]

    @property
    def f_ext(self) -> float:
        """External force on the valve [N], positive toward the seat."""
        return float(self.FE[self.column])

    @f_ext.setter
    def f_ext(self, value: float) -> None:
        self._touch()
        self.FE[self.column] = value

    def set_gas_load(self, head_area: float, port_pressure: float, phase: float) -> None:
        """The cylinder pressure acts on this valve's head: area [m^2] (0: no gas load), the
        pressure behind it [Pa], its cylinder's intake TDC in the engine cycle [rad]."""
        self._touch()
        self.loads.set_valve(self.column, head_area, port_pressure, phase)

    def set_crank(self, t0: float, angle: float, speed: float, accel: float) -> None:
        """The crank's motion from t0 [s] on (angle [rad], speed [rad/s], acceleration
        [rad/s^2]) for the gas loads of the next advance: the crank state that began the tick."""
        if self.loads.crank_changes(t0, angle, speed, accel):
            self._crank_changed()
            self.loads.set_crank(t0, angle, speed, accel)

    def set_cylinder_trace(self, table) -> None:
        """The cylinder pressure [Pa] over the cylinder's 720 deg cycle, uniformly from 0
        (model.cylinder.pressure_trace)."""
        self._crank_changed()
        self.loads.set_trace(table)

    def _crank_changed(self) -> None:
        self._touch()

    @property
    def t(self) -> float:
        return self.k * self.dt

    def set_params(self, params: ValveParams) -> None:
        """Change the parameters mid-run; the state carries over. dt cannot change (grid)."""
        params.validate()
        if params.dt != self.dt:
            raise ParameterError('dt', params.dt, f'only {self.dt} s at run time',
                                 'the sample grid is fixed at start')
        self._touch()
        self.params = params
        self.P[:, self.column] = pack(params)
        self.FE[self.column] = params.external_force

    def command(self, execution_time: float, command: float | str) -> None:
        """Queue a solenoid command (OPEN +1, CLOSE -1, HOLD 0 or the names) at its time."""
        u = COMMAND_U[command] if isinstance(command, str) else float(command)
        if not math.isfinite(execution_time):
            raise ParameterError('execution_time', execution_time, 'finite times [s]')
        self._before_command(execution_time)
        i = bisect.bisect_right(self._cmd_t, execution_time)
        self._cmd_t.insert(i, float(execution_time))
        self._cmd_u.insert(i, u)

    def queued(self, execution_time: float, command: float | str) -> bool:
        """True if this solenoid command (time and command, as queued) waits in the queue: not
        yet applied."""
        u = COMMAND_U[command] if isinstance(command, str) else float(command)
        i = bisect.bisect_left(self._cmd_t, execution_time)
        while i < len(self._cmd_t) and self._cmd_t[i] == execution_time:
            if self._cmd_u[i] == u:
                return True
            i += 1
        return False

    def withdraw(self, execution_time: float, command: float | str) -> bool:
        """Take a queued solenoid command (time and command, as queued) out of the queue before
        it is applied; False (nothing changed) if it is not queued."""
        if not self.queued(execution_time, command):
            return False
        u = COMMAND_U[command] if isinstance(command, str) else float(command)
        self._before_command(execution_time)  # (a bank's share computed with it is rolled back)
        i = bisect.bisect_left(self._cmd_t, execution_time)
        while self._cmd_u[i] != u:
            i += 1
        del self._cmd_t[i]
        del self._cmd_u[i]
        return True

    def reset(self, state: np.ndarray | None = None) -> None:
        """Replace the state (default: at rest on the seat, CLOSE held) and restart the event
        monitor from it; every queued command is dropped and the time t is kept (a plant's
        safe state)."""
        self.state[:] = rest_state(self.params) if state is None else np.asarray(state, float)
        self.monitor[:] = new_monitor(self.state)
        self.clear_commands()

    def clear_commands(self) -> None:
        """Drop every queued solenoid command."""
        self._touch()
        self._cmd_t.clear()
        self._cmd_u.clear()

    def jump_to(self, t: float) -> None:
        """Move to the last grid point at or before t [s] without integrating; the state is
        kept (a plant joining a running clock at rest)."""
        self._touch()
        self.k = int(math.floor(t / self.dt + 1e-9))

    @property
    def queued_commands(self) -> int:
        """Solenoid commands queued and not yet applied."""
        return len(self._cmd_t)


class Valve(_ValveColumn):
    """One valve plant on the grid t_k = k dt, starting at rest (CLOSE held) at t = t0.

    A bank of one (advance_bank): its results are bit-identical to the same valve in a
    ValveBank.
    """

    def __init__(self, params: ValveParams | None = None, t0: float = 0.0, decimation: int = 1,
                 state: np.ndarray | None = None, validate: bool = True):
        params = params or ValveParams()
        # column 0 of a structure-of-arrays block of its own (NB columns, equations.NB)
        self._init_column(np.zeros((N_STATE, NB)), np.zeros((N_PARAMS, NB)), np.zeros(NB),
                          np.zeros((1, N_MONITOR)), 0, params, params.dt, t0, decimation, validate, Loads())
        self.S[:, 0] = rest_state(params) if state is None else np.array(state, float)
        self.mons[0] = new_monitor(self.state)
        self.results = np.zeros((1, N_RESULT), np.int64)

    def advance_to(self, t_end: float, raise_on_error: bool = True) -> Advance:
        """Integrate up to the last grid point at or before t_end."""
        k_end = int(math.floor(t_end / self.dt + 1e-9))
        return self.advance_steps(max(0, k_end - self.k), raise_on_error)

    def advance_steps(self, n: int, raise_on_error: bool = True) -> Advance:
        t_end = (self.k + n) * self.dt
        n_cmd = bisect.bisect_right(self._cmd_t, t_end)
        cmd_t = np.array([self._cmd_t[:max(n_cmd, 1)] or [np.inf]])
        cmd_u = np.array([self._cmd_u[:max(n_cmd, 1)] or [0.0]])
        n_samples = (self.k + n) // self.decimation - self.k // self.decimation
        samples = np.empty((1, max(n_samples, 0), N_SAMPLE_COLS))
        events = np.empty((1, 8 + int(n * self.dt / 1e-3), N_EVENT_FIELDS))
        advance_bank(_bank(self), Call(n=1, k0=self.k, n_steps=n, dt=self.dt, cmd_t=cmd_t, cmd_u=cmd_u,
                                       n_cmd=np.array([n_cmd], np.int64), decim=self.decimation,
                                       samples=samples, events=events))
        r = self.results[0]
        self.k += int(r[R_DONE])
        applied = int(r[R_APPLIED])
        del self._cmd_t[:applied]
        del self._cmd_u[:applied]
        out = Advance(samples[0, :r[R_SAMPLES]],
                      [dict(zip(EVENT_FIELDS, map(float, e))) for e in events[0, :r[R_EVENTS]]],
                      int(r[R_RK4]), applied, int(r[R_STATUS]))
        if out.status != STATUS_OK and raise_on_error:
            raise IntegrationError(out.status, self.t, self.state)
        return out


def warm_up(params: ValveParams | None = None, rail: 'RailParams | None' = None) -> None:
    """Load (or compile) the numba kernels now, on a throwaway valve (and rail), so that the
    first real clock tick of a plant is not delayed by seconds of JIT loading."""
    Valve(params, validate=False).advance_steps(2)
    if rail is not None:
        bank = RailBank(rail, (params or ValveParams()).dt)
        bank.member(params or ValveParams(), validate=False).advance_to(2 * bank.dt)


class ValveBank:
    """Many valves (or parameter sets) on one grid, advanced together in one kernel call.

    States and parameters are held as structure of arrays, one column per valve
    (``S`` (N_STATE, n), ``P`` (N_PARAMS, n)), so that advance_bank steps them in SIMD
    lanes. Each valve's results are bit-identical to the same valve alone (``Valve``).
    """

    def __init__(self, params_list: list[ValveParams], decimation: int = 1, max_commands: int = 16):
        if not params_list:
            raise ParameterError('params_list', [], 'at least one ValveParams')
        dts = {p.dt for p in params_list}
        if len(dts) != 1:
            raise ParameterError('dt', sorted(dts), 'one dt for every valve of a bank')
        if len(params_list) > NB:
            raise ParameterError('params_list', f'{len(params_list)} valves', f'at most {NB} per bank',
                                 'equations.NB; use several banks')
        for p in params_list:
            p.validate()
        self.params = list(params_list)
        self.dt = dts.pop()
        self.n = n = len(params_list)
        self.P = np.zeros((N_PARAMS, NB))
        self.P[:, :n] = np.stack([pack(p) for p in params_list], axis=1)
        self.S = np.zeros((N_STATE, NB))
        self.S[:, :n] = np.stack([rest_state(p) for p in params_list], axis=1)
        self.mons = np.stack([new_monitor(self.S[:, i]) for i in range(n)])
        self.FE = np.zeros(NB)
        self.FE[:n] = [p.external_force for p in params_list]
        self.loads = Loads()
        if isinstance(decimation, bool) or not isinstance(decimation, (int, np.integer)) or decimation < 1:
            raise ParameterError('decimation', decimation, 'integers >= 1')
        self.decimation = int(decimation)
        self.k = 0
        self.cmd_t = np.full((self.n, max_commands), np.inf)
        self.cmd_u = np.zeros((self.n, max_commands))
        self.n_cmd = np.zeros(self.n, np.int64)
        self.results = np.zeros((self.n, N_RESULT), np.int64)

    @property
    def states(self) -> np.ndarray:
        """(n, N_STATE) view of the states."""
        return self.S[:, :self.n].T

    def command(self, i: int, execution_time: float, command: float | str) -> None:
        u = COMMAND_U[command] if isinstance(command, str) else float(command)
        if not (isinstance(i, (int, np.integer)) and 0 <= i < self.n):
            raise ParameterError('valve index', i, f'0 .. {self.n - 1}')
        if not math.isfinite(execution_time):
            raise ParameterError('execution_time', execution_time, 'finite times [s]')
        j = int(self.n_cmd[i])
        if j >= self.cmd_t.shape[1]:
            raise ParameterError(f'commands of valve {i}', j + 1, f'at most {self.cmd_t.shape[1]} queued',
                                 'max_commands of the bank')
        self.cmd_t[i, j] = execution_time
        self.cmd_u[i, j] = u
        order = np.argsort(self.cmd_t[i, :j + 1], kind='stable')
        self.cmd_t[i, :j + 1] = self.cmd_t[i, order]
        self.cmd_u[i, :j + 1] = self.cmd_u[i, order]
        self.n_cmd[i] = j + 1

    def _consume_commands(self) -> None:
        """Drop the commands the last kernel call applied."""
        for i in range(self.n):
            a = int(self.results[i, R_APPLIED])
            if a:
                m = int(self.n_cmd[i])
                self.cmd_t[i, :m - a] = self.cmd_t[i, a:m]
                self.cmd_u[i, :m - a] = self.cmd_u[i, a:m]
                self.cmd_t[i, m - a:] = np.inf
                self.n_cmd[i] = m - a

    def advance_steps(self, n: int):
        """Advance every valve n steps; returns (samples (n_valves, S, 8), events list per valve)."""
        n_samples = (self.k + n) // self.decimation - self.k // self.decimation
        samples = np.empty((self.n, max(n_samples, 0), N_SAMPLE_COLS))
        events = np.empty((self.n, 8 + int(n * self.dt / 1e-3), N_EVENT_FIELDS))
        advance_bank(_bank(self), Call(n=self.n, k0=self.k, n_steps=n, dt=self.dt, cmd_t=self.cmd_t,
                                       cmd_u=self.cmd_u, n_cmd=self.n_cmd, decim=self.decimation,
                                       samples=samples, events=events))
        # the bookkeeping of every valve first, so that the bank stays consistent when one
        # valve's guard tripped: the others stand at the bank's new time, the failed one at
        # its last good state (IntegrationError.t)
        bad = np.nonzero(self.results[:self.n, R_STATUS] != STATUS_OK)[0]
        self._consume_commands()
        self.k += n
        if len(bad):
            i = int(bad[0])
            raise IntegrationError(int(self.results[i, R_STATUS]),
                                   (self.k - n + self.results[i, R_DONE]) * self.dt, self.S[:, i])
        evs = [[dict(zip(EVENT_FIELDS, map(float, e))) for e in events[i, :self.results[i, R_EVENTS]]]
               for i in range(self.n)]
        return samples, evs


class _MemberBlock:
    """The structure-of-arrays block that the members of a SharedBank or a RailBank share (one
    column each, equations.NB at most), and the check that a valve may join it."""

    def __init__(self, dt: float, max_members: int):
        if not (0 < max_members <= NB):
            raise ParameterError('max_members', max_members, f'[1, {NB}]')
        self.dt = float(dt)
        self.max_members = max_members
        self.members: list = []
        self.S = np.zeros((N_STATE, NB))
        self.P = np.zeros((N_PARAMS, NB))
        self.FE = np.zeros(NB)
        self.mons = np.zeros((NB, N_MONITOR))
        self.results = np.zeros((NB, N_RESULT), np.int64)
        self.loads = Loads()
        self.kernel_calls = 0

    def _check_joins(self, params: ValveParams, what: str) -> None:
        """Room for one more valve, and the block's dt."""
        if len(self.members) >= self.max_members:
            raise ParameterError(f'valves of {what}', len(self.members) + 1, f'at most {self.max_members}')
        if params.dt != self.dt:
            raise ParameterError('dt', params.dt, f'{self.dt} s, the dt of the other valves of {what}',
                                 'one bank, one grid')

    def _sampling(self, k0: int, n_steps: int) -> tuple[int, np.ndarray]:
        """The kernel's decimation for a step from grid point k0 (the members' common divisor:
        the kernel keeps only the samples some member publishes) and its samples array."""
        decim = math.gcd(*self._decimations())
        rows = (k0 + n_steps) // decim - k0 // decim
        return decim, np.empty((len(self.members), rows, N_SAMPLE_COLS))

    def _decimations(self) -> list:
        return [m.decimation for m in self.members] or [1]

    @staticmethod
    def _member_samples(m, samples: np.ndarray, n: int, k0: int, decim: int) -> np.ndarray:
        """Member m's samples among the n rows the kernel kept from grid point k0 on (every
        decim-th grid point): a copy, those of its own decimation."""
        rows = samples[m.column, :n]
        if m.decimation == decim:
            return rows.copy()
        ks = (k0 // decim + 1 + np.arange(n)) * decim
        return rows[ks % m.decimation == 0]


class SharedBank(_MemberBlock):
    """The valves of one process on one grid, integrated together, each behind a Valve API.

    ``member(params, decimation)`` returns a ``BankValve``: it takes commands, parameters,
    resets and jumps like a ``Valve``, and its ``advance_to(t)`` steps, in one
    ``advance_bank`` call, every member that stands at the same grid point (the members'
    columns in SIMD lanes); the others find their share precomputed on their own call.
    Members share dt; up to equations.NB of them.

    Exactness: a member's precomputed share is provisional until the member consumes it
    with advance_to for that same time. Until then the member keeps its own time (``t``)
    and anything that would have changed the share (reset, jump_to, set_params, f_ext, a
    command for a time before the share's end, advance_to another time, touching
    ``state`` or ``monitor``) first rolls the member back to where it was, and the member
    is then stepped on its own. So every member's results are bit-identical to a lone
    Valve's, whatever the order of the members' calls (tested).
    """

    def __init__(self, dt: float, max_members: int = NB):
        super().__init__(dt, max_members)

    def member(self, params: ValveParams, decimation: int = 1, t0: float = 0.0,
               validate: bool = True) -> 'BankValve':
        self._check_joins(params, 'a shared bank')
        m = BankValve(self, len(self.members), params, decimation, t0, validate)
        self.members.append(m)
        return m

    def _step_group(self, k: int, n_steps: int) -> None:
        """Step every member at grid point k with no share pending by n_steps, in one call."""
        n = len(self.members)
        group = [m for m in self.members if m.k == k and m._pending is None]
        K = max([1] + [len(m._cmd_t) for m in group])
        cmd_t = np.full((n, K), np.inf)
        cmd_u = np.zeros((n, K))
        n_cmd = np.zeros(n, np.int64)
        t_end = (k + n_steps) * self.dt
        self.results[:n, R_STATUS] = STATUS_IDLE
        undo = {}
        for m in group:
            j = m.column
            self.results[j, R_STATUS] = STATUS_OK
            c = bisect.bisect_right(m._cmd_t, t_end)
            cmd_t[j, :c] = m._cmd_t[:c]
            cmd_u[j, :c] = m._cmd_u[:c]
            n_cmd[j] = c
            undo[j] = (self.S[:, j].copy(), self.mons[j].copy())
        decim, samples = self._sampling(k, n_steps)
        events = np.empty((n, 8 + int(n_steps * self.dt / 1e-3), N_EVENT_FIELDS))
        advance_bank(_bank(self), Call(n=n, k0=k, n_steps=n_steps, dt=self.dt, cmd_t=cmd_t, cmd_u=cmd_u,
                                       n_cmd=n_cmd, decim=decim, samples=samples, events=events))
        self.kernel_calls += 1
        for m in group:
            j = m.column
            r = self.results[j]
            adv = Advance(self._member_samples(m, samples, r[R_SAMPLES], m.k, decim),
                          [dict(zip(EVENT_FIELDS, map(float, e))) for e in events[j, :r[R_EVENTS]]],
                          int(r[R_RK4]), int(r[R_APPLIED]), int(r[R_STATUS]))
            m._pending = (k + n_steps, m.k + int(r[R_DONE]), adv, undo[j])
        self.results[:n, R_STATUS] = STATUS_OK


class BankValve(_ValveColumn):
    """One member of a SharedBank: the Valve API over its column (see SharedBank)."""

    def __init__(self, bank: SharedBank, column: int, params: ValveParams, decimation: int,
                 t0: float, validate: bool):
        self.bank = bank
        # a share computed by a peer's call: (k asked, k reached, Advance, (state, monitor) before)
        self._pending = None
        self._init_column(bank.S, bank.P, bank.FE, bank.mons, column, params, bank.dt, t0, decimation,
                          validate, bank.loads)
        self.reset()

    def _touch(self) -> None:
        """Undo a share not yet consumed: the column as it was, the member on its own again."""
        if self._pending is not None:
            state, mon = self._pending[3]
            self.S[:, self.column] = state
            self.mons[self.column] = mon
            self._pending = None

    def _before_command(self, execution_time: float) -> None:
        if self._pending is not None and execution_time <= self._pending[0] * self.dt:
            self._touch()  # the share was computed without this command

    def _crank_changed(self) -> None:
        for m in self.bank.members:  # every waiting share was computed with the old crank motion
            m._touch()

    def advance_to(self, t_end: float, raise_on_error: bool = True) -> Advance:
        k_end = int(math.floor(t_end / self.dt + 1e-9))
        if self._pending is not None and self._pending[0] != k_end:
            self._touch()
        if self._pending is None:
            if k_end <= self.k:
                return Advance(np.empty((0, N_SAMPLE_COLS)), [], 0, 0, STATUS_OK)
            self.bank._step_group(self.k, k_end - self.k)
        _, k_done, out, _ = self._pending
        self._pending = None
        self.k = k_done
        del self._cmd_t[:out.commands_applied]
        del self._cmd_u[:out.commands_applied]
        if out.status != STATUS_OK and raise_on_error:
            raise IntegrationError(out.status, self.t, self.state)
        return out


class BankPool:
    """Shared banks for any number of valves: a member goes to a bank of its dt with room,
    a new one when all are full (equations.NB valves each)."""

    def __init__(self):
        self.banks: list[SharedBank] = []

    def member(self, params: ValveParams, decimation: int = 1, t0: float = 0.0,
               validate: bool = True) -> BankValve:
        for b in self.banks:
            if b.dt == params.dt and len(b.members) < b.max_members:
                return b.member(params, decimation, t0, validate)
        self.banks.append(SharedBank(params.dt))
        return self.banks[-1].member(params, decimation, t0, validate)


class RailBank(_MemberBlock):
    """The valves of one supply rail (params.RailParams) in one process, integrated together
    with the rail as one coupled ODE (integrator.advance_rail), each behind a Valve API
    (``RailValve``): the plant nodes of a plant_container or of the in-process harness that
    share a rail, or an offline study.

    The rail and its valves are one ODE, so they have one time: ``advance_to(t)`` of any
    member steps the rail and every member to t in one advance_rail call, with every command
    queued by then; the other members find their share of samples and events waiting for
    their own call. Members join at rest at the rail's pressure. Two rules follow from the
    single time base, each the physical one:

    * a command for a time the rail has already passed (a peer stepped the rail first in the
      same tick) takes effect at the rail's time, the start of its next step;
    * a member that jumps (RailValve.jump_to: joins a clock, a new run) keeps the shares that
      start where it jumps to; before the rail's first step, or back in time (a new run), it
      moves the rail there; otherwise it joins the rail at the rail's time. The other members
      keep their own time until they jump or advance, so that each plant sees the clock go back
      itself. A member whose guard tripped is held by the kernel at its last good state, out
      of the rail's flow sum, until its plant resets it; it rejoins at the rail's time.

    Rail samples (integrator.RAIL_COLUMNS) wait in ``take_rail_samples()``: those of every
    grid point that a member's decimation or ``rail_decimation`` keeps (the kernel keeps every
    multiple of their common divisor).
    """

    def __init__(self, rail: RailParams, dt: float, max_members: int = NB):
        super().__init__(dt, max_members)
        self.rail = rail.validate()
        self.R = np.zeros(N_RAIL)
        self.RP = None
        self.k = 0
        self._stepped = False
        self._rail_samples: list[np.ndarray] = []
        self.rail_rows_step = 0  # the grid points between the rows waiting (the kernel's decimation; 0: none)
        self.after_step = None  # called after every kernel call (e.g. to publish the rail samples)
        self.rail_decimation = 1  # the rail samples wanted: every n-th grid point [1]

    def _decimations(self) -> list:
        return super()._decimations() + [self.rail_decimation]

    def member(self, params: ValveParams, decimation: int = 1, t0: float = 0.0,
               validate: bool = True) -> 'RailValve':
        self._check_joins(params, 'a rail')
        self.rail.validate_for([m.params for m in self.members] + [params])
        if not self.members:
            self.RP = pack_rail(self.rail, params)
            self.k = int(round(t0 / self.dt))
        m = RailValve(self, len(self.members), params, decimation, validate)
        self.members.append(m)
        if not self._stepped:
            self._settle()
        return m

    def steady_pressure(self) -> float:
        """The rail pressure at which the pump's delivery balances the relief valve and the
        members' leakage at rest [Pa] (bisection)."""
        leak = sum(m.params.leakage_coefficient * m.params.supply_pressure for m in self.members
                   if m.supply_line_open)
        lo, hi = 1e5, 20.0 * self.rail.pump_pressure
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if pump_demand(mid, self.RP) - rail_flows(mid, self.RP)[0] - leak > 0.0:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def _settle(self) -> None:
        """Rail at its steady pressure, every member at rest at it, its queued commands kept (before
        the first step)."""
        p = self.steady_pressure()
        self.R[:] = 0.0
        self.R[R_P] = p
        self.R[R_Q_PUMP] = pump_demand(p, self.RP)
        for m in self.members:
            m.rest_pressure = p
            queued = m._cmd_t[:], m._cmd_u[:]  # (a member's commands outlive a later member's joining)
            m.reset()
            m._cmd_t[:], m._cmd_u[:] = queued

    @property
    def pressure(self) -> float:
        """Rail pressure p_r [Pa]."""
        return float(self.R[R_P])

    def take_rail_samples(self) -> np.ndarray:
        """The rail samples of every step since the last call ((rows, N_RAIL_COLS)), every
        rail_rows_step-th grid point (or a divisor of it, as members joined and left) until the
        next call."""
        rows = self._rail_samples
        out = (rows[0] if len(rows) == 1 else np.concatenate(rows)) if rows else np.empty((0, N_RAIL_COLS))
        self._rail_samples = []
        return out

    def _step(self, k_end: int) -> None:
        """Step the rail and every member from self.k to k_end in one kernel call."""
        n = len(self.members)
        n_steps = k_end - self.k
        K = max([1] + [len(m._cmd_t) for m in self.members])
        cmd_t = np.full((n, K), np.inf)
        cmd_u = np.zeros((n, K))
        n_cmd = np.zeros(n, np.int64)
        t_end = k_end * self.dt
        for m in self.members:
            c = bisect.bisect_right(m._cmd_t, t_end)
            cmd_t[m.column, :c] = m._cmd_t[:c]
            cmd_u[m.column, :c] = m._cmd_u[:c]
            n_cmd[m.column] = c
        self.results[:n, R_STATUS] = [STATUS_IDLE if m.held else STATUS_OK for m in self.members]
        decim, samples = self._sampling(self.k, n_steps)
        rail_samples = np.empty((samples.shape[1], N_RAIL_COLS))
        events = np.empty((n, 8 + int(n_steps * self.dt / 1e-3), N_EVENT_FIELDS))
        done, ns = advance_rail(_bank(self), Rail(R=self.R, RP=self.RP, samples=rail_samples),
                                Call(n=n, k0=self.k, n_steps=n_steps, dt=self.dt, cmd_t=cmd_t, cmd_u=cmd_u,
                                     n_cmd=n_cmd, decim=decim, samples=samples, events=events))
        self.kernel_calls += 1
        self._stepped = True
        self._rail_samples.append(rail_samples[:ns].copy())
        self.rail_rows_step = math.gcd(self.rail_rows_step, decim) if len(self._rail_samples) > 1 else decim
        k0 = self.k
        self.k = k0 + done  # a rail guard stops every member at the last good step
        results = self.results[:n].tolist()  # (Python ints: a numpy row's items cost more to read)
        for m in self.members:
            r = results[m.column]
            if r[R_STATUS] == STATUS_IDLE:
                continue
            a = r[R_APPLIED]
            del m._cmd_t[:a]
            del m._cmd_u[:a]
            if not m._shares:
                m._shares_from = k0
            n_ev = r[R_EVENTS]
            m._shares.append(Advance(self._member_samples(m, samples, r[R_SAMPLES], k0, decim),
                                     [dict(zip(EVENT_FIELDS, map(float, e))) for e in events[m.column, :n_ev]]
                                     if n_ev else [], r[R_RK4], a, r[R_STATUS]))
            if r[R_STATUS] != STATUS_OK:
                m.held = True
                m._held_at = k0 + r[R_DONE]
        if self.after_step is not None:
            self.after_step()


class RailValve(_ValveColumn):
    """One member of a RailBank: the Valve API over its column (see RailBank)."""

    def __init__(self, bank: RailBank, column: int, params: ValveParams, decimation: int,
                 validate: bool):
        self.bank = bank
        self._shares: list[Advance] = []
        self._shares_from = 0   # the grid point the first waiting share starts at
        self.held = False       # guard tripped: out of the rail until reset
        self._held_at = 0
        self.rest_pressure = bank.pressure or params.supply_pressure
        self.supply_line_open = True  # False: the supply line is cut off from the rail (set_supply_line)
        self._init_column(bank.S, bank.P, bank.FE, bank.mons, column, params, bank.dt, bank.k * bank.dt,
                          decimation, validate, bank.loads)
        self.k = bank.k
        self.reset()

    def set_params(self, params: ValveParams) -> None:
        """As Valve.set_params; a cut supply line stays cut."""
        super().set_params(params)
        self._pack_line()

    def set_supply_line(self, open_: bool) -> None:
        """Open (True) or cut (False) the valve's supply line from the rail: cut, its conductance
        G_s is 0 in the kernel, so the distributor draws only on the oil left in the line's
        capacitance C_s and the rail no longer feeds it (a blocked or broken line); the state
        carries over."""
        self._touch()
        self.supply_line_open = bool(open_)
        self._pack_line()

    def _pack_line(self) -> None:
        self.P[P_GS, self.column] = self.params.supply_conductance if self.supply_line_open else 0.0

    def reset(self, state: np.ndarray | None = None) -> None:
        """As Valve.reset; the rest state is at the rail's pressure, and a held member rejoins
        the rail at the rail's time."""
        if state is None:
            state = rest_state(dataclasses.replace(self.params, supply_pressure=self.bank.pressure
                                                   or self.rest_pressure))
        super().reset(state)
        if self.held:
            self.held = False
            self.k = self.bank.k

    def jump_to(self, t: float) -> None:
        """Join the rail's clock at t: the shares waiting from t on are kept (a peer stepped the
        rail from there first); before the rail's first step, or to a time before the rail's (a
        new run: the clock went back), the rail moves there, dropping every waiting share,
        while the other members keep their own time until they jump too; any other time joins
        the rail at its time."""
        k = int(math.floor(t / self.dt + 1e-9))
        b = self.bank
        if self._shares and k == self._shares_from:
            self.k = k
        elif not b._stepped or k < b.k - 1:
            b.k = k
            for m in b.members:
                m._shares.clear()
            self.k = k
        else:
            self._shares.clear()
            self.k = b.k

    def advance_to(self, t_end: float, raise_on_error: bool = True) -> Advance:
        k_end = int(math.floor(t_end / self.dt + 1e-9))
        b = self.bank
        if not self.held and not self._shares and self.k != b.k:
            self.k = b.k  # rejoined (or the rail moved by a peer's jump): the rail's time is the member's
        if b.k < k_end and not self.held:
            b._step(k_end)
        shares, self._shares = self._shares, []
        if not shares:
            return Advance(np.empty((0, N_SAMPLE_COLS)), [], 0, 0, STATUS_OK)
        if len(shares) == 1:  # one kernel call since the last advance: the common case
            out = shares[0]
        else:
            out = Advance(np.concatenate([s.samples for s in shares]), [e for s in shares for e in s.events],
                          sum(s.rk4_steps for s in shares), sum(s.commands_applied for s in shares),
                          next((s.status for s in shares if s.status != STATUS_OK), STATUS_OK))
        self.k = self._held_at if self.held else b.k
        if out.status != STATUS_OK and raise_on_error:
            raise IntegrationError(out.status, self.t, self.state)
        return out
