"""Plant core (no ROS): one valve's solenoid commands, join, integration, events, faults.
plant_node is its ROS adapter.

    core = PlantCore('cyl1_intake1', ValveParams())
    verdict = core.on_command(cmd, stamp)            # None (accepted) or why not
    tick = core.on_crank(t, angle, speed, setpoint, acceleration=a)  # -> Tick(batch, events, status, logs, alarm)

Time base: the crank states (one per clock tick); the core integrates the physics core
(hvts_ros.model.valve.Valve) up to the time of each, and measures events against the
crank angle of engine.CrankTrack (each crank state's speed, acceleration and set point).
A crank state with the time of the newest one is a repeat (a lockstep crank that waits sends
it again): it is answered with a status and changes nothing.

Events name the commands they answer as the ECU numbered them: ecu_epoch and the
sequences of the OPEN that began the actuation (the last one in force at lift-off),
the HOLD that stopped it at partial lift and the CLOSE that ended it (the last ones
in force before the valve came down, of the OPEN's epoch, not before the OPEN); 0 for
a command there was none of (e.g. a CLOSE of the driver watchdog, which no ECU sent).

Commands are applied exactly at their execution time inside the step sequence. Bad
commands never stop the plant; each is counted by reason (REJECT_REASONS):
  unknown_valve    a valve_id that names no valve of this plant's cylinder (on the cylinder's
                   command topic; a command for another valve of it is that plant's, 'other_valve');
  nonfinite_time   execution_time NaN or inf;
  unknown_command  command not HOLD, OPEN or CLOSE;
  bad_target_lift  target_lift not finite, negative, or between 0 and LIFT_MIN;
  stale_sender     ecu_epoch older than the command stream the plant follows;
  bad_sender       ecu_epoch more than EPOCH_SKEW_NS (5 s) ahead of the plant's wall clock
                   (no ECU starts in the future: a stray peer that would otherwise take the
                   valve over);
  out_of_order     sequence not greater than the last accepted one of the same epoch;
  sequence_jump    sequence further past the last accepted one than the stream can have sent
                   since it (COMMAND_BURST + max_command_rate x the sim time since): a stray
                   number that would lock every later real command out, while a stream cut
                   off for any time is followed again;
  unknown_superseded  a revision (supersedes != 0) naming no command of its own stream
                   (ecu_epoch) that the plant holds in force, not an earlier sequence, or one of
                   another command (an OPEN replaces an OPEN);
  superseded_applied  a revision whose command has been applied already (its time came: the
                   revision came too late to re-time it);
  too_far_ahead    execution_time more than max_command_horizon after the plant time;
  valve_fault      an OPEN or HOLD while the plant is in its safe state;
  rate_limited     more than max_command_rate commands per second of sim time for this
                   valve beyond a burst of COMMAND_BURST: a flood's excess, refused after a
                   few comparisons and before any work on the valve, so that it cannot starve
                   the plant (or the other plants of its process) of time for the crank
                   states. Only a command that would be taken uses the budget: a flood of
                   commands refused for another reason costs the ECU's stream nothing.
A refused command changes no state but the counts of commands received and refused: no
sequence, newest stamp, rate budget, epoch or history of commands heard.

Revisions: a command with `supersedes` = s (its ECU re-times a command not yet applied, because
its prediction of the target's time moved) is a command of the stream like any other (its own,
next sequence: lockstep's handshake counts it) that, once taken, replaces the queued command of
sequence s of its epoch: that one is taken out of the valve's queue and out of the commands in
force, so that an event names the revision's sequence, the command actually applied
(commands_revised counts them). One that names no such command, or one applied already, is
refused (unknown_superseded, superseded_applied) before it is taken: it changes nothing. In the
safe state and under stuck_spool a revision goes the way of any command (refused valve_fault,
ignored), without a check of the command it names.
Every command for this valve is counted once on arrival (commands_received; a lone plant
hears the ECU's commands through two readers, the second copy is a duplicate). A command lost
in transport shows as a gap in the sequence of the stream followed (one ecu_epoch: the
ECU numbers each valve's commands 1, 2, 3, ...) and is counted as lost_commands (WARN):
a refused command leaves such a gap too (it changes no sequence), so that lost_commands
counts the stream's commands not taken in sequence, lost or refused on arrival;
one that comes after all, behind later ones, is taken off that count and applied in its
place in time (its time passed: a missed deadline, and 'superseded', not applied, if a later
command has taken effect since);
the plant also reports the newest (ecu_epoch, sequence) heard, which a lockstep crank
compares with what the ECU says it sent before it advances the clock.
A jump in the sequence is taken (commands lost on the way), and the commands below it come
as late ones; a second command under the number of a jump not yet followed by its successor
is taken too (one of the two is a stray's, and this one comes with the stream that filled
the gap), so that no single stray number in reach locks the ECU's commands out.
The command stream is identified by its ecu_epoch (the sending ECU's start time): a
later epoch takes the valve over (a restarted ECU starts again at sequence 1), logged at
ERROR naming both epochs. When the new stream is silent for one engine cycle while the
previous one still sends (a stray sender's single command), the plant goes back to the
previous stream, ERROR, and refuses the silent epoch from then on. A
command whose time has passed is applied at once and counted as a missed deadline.

Solenoid-driver watchdog (driver_watchdog [s], as real drivers do on a bus timeout):
when the last command in force is OPEN or HOLD and no command has come for
driver_watchdog of sim time after it (longer than any plausible opening), the driver
falls back to CLOSE at that time; reported at ERROR until the next command arrives.

No command at all for SILENT_CYCLES engine cycles while the crank turns (the ECU dead or
cut off, also with the valve closed and in real time): ERROR until a command comes.

Crank states that do not follow the plant's clock: one further than max_crank_step [s]
ahead of the plant time (a stray stamp would otherwise make the plant integrate, allocate
and publish for the whole gap), or one behind it. Either is a genuine clock (a crank that
restarted: a new run; a clock that ran on without this plant, left out of a lockstep or
its process stalled) or a stray's (a stale recording played back, a second crank, a
hostile peer), and no stray state or short burst may take the valve out of its run.
Decision (engine.RunGuard, which the ECU core applies too): such a state is refused,
counted as crank_states_refused and answered with a status (one sent again is answered
only), unless it is the NEW_RUN_STATES-th (3) of such states that came in a row, each a
plausible tick after the one before, while the running clock has been silent for
RESTART_SILENCE (0.5 s) of wall time (a restarted crank is a new process: its predecessor
is gone; a plant left behind no longer hears its own time; a stray sends while the genuine
crank still runs, and a lockstep crank that waits sends its state again every 0.1 s). The
plant then joins that clock at once, at rest, from its previous tick. The writer's identity
(publisher GID) does not decide it: a restarted crank is a new writer too.

Numerical guard: a non-finite state, a negative absolute pressure or a lift far past
the stroke (the integrator's status) puts the plant in its safe state: the valve at
rest on its seat with the spool held at CLOSE, only CLOSE commands accepted from then
on, integration going on, ERROR with the cause.

Fault injection (`fault`, for testing the ECU's monitoring): FAULTS, one entry each in the fault
registry (hvts_ros/faults.py: what it does to the valve with its own supply and on a rail, and the
ECU fault kind expected to detect it); 'none' is a normal valve.

Join: a plant that starts while the clock is already running joins it at rest on its
seat. With a start gate (the adapter's `gate` argument: why the plant's topics are not
yet heard) it waits for its listeners. On a running clock (t > 0) it joins only once
its streams agree: one of the newest commands taken for its valve (through either reader)
was sent within two clock ticks of the time t of the crank state in hand, and the step from
the previous crank state is a plausible tick (at most max_crank_step: the plant integrates
it at the join). It then starts at the previous clock
time (one tick back), so that a command due within the current tick is applied on
time. (A reliable DDS reader that matched a writer late holds back that writer's
samples until the earlier ones are repaired, so for a while after a start one stream
runs ahead of another, by up to 0.6 s of sim time.) Commands heard before the join are
kept (the newest 64 in stream order, also those from the writer's history: a plant that
starts late reads the ECU's last commands, TRANSIENT_LOCAL, so that one sent before its
reader matched is not missed) and replayed at the join in stream order; those for a time before the join, and any
backlog that arrives later for such a time, are counted as ignored_before_join.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from .engine import (CYCLE, NEW_RUN_STATES, RESTART_SILENCE, CrankTrack, RunGuard, cylinder_offset, parse_valve_id,
                     rad_s_to_rpm)
from .faults import FAULT_NAMES
from .model.cylinder import CylinderParams, pressure_trace
from .model.equations import S_PA
from .model.integrator import C_PS, C_T
from .model.params import ParameterError, ValveParams
from .model.valve import IntegrationError, RailBank, Valve
from .parameters import CYLINDERS, PLANT, PLANT_SETTINGS as SETTINGS  # noqa: F401 (SETTINGS: each takes effect at run time)
from .schema import COMMAND_U, ERROR, OK, WARN, Command, PlantStatusData, ValveEventData

FAULTS = FAULT_NAMES  # the fault registry's names (faults.py)
REJECT_REASONS = ('nonfinite_time', 'unknown_valve', 'unknown_command', 'bad_target_lift', 'stale_sender',
                  'bad_sender', 'out_of_order', 'sequence_jump', 'unknown_superseded', 'superseded_applied',
                  'too_far_ahead', 'valve_fault', 'rate_limited')
LIFT_MIN = 1.5e-3          # [m] smallest partial-lift target (0: full lift)
EPOCH_SKEW_NS = 5 * 10**9  # [ns] an ecu_epoch further ahead of the plant's wall clock is refused
RECENT_STAMPS = 8          # [1] send stamps of the newest commands taken, for the join
ABANDONED_KEPT = 8         # [1] command streams left for their silence, refused from then on
NOTES_KEPT = 16            # [1] log lines of commands kept for the next tick
BEFORE_JOIN_KEPT = 64       # [1] commands of this valve kept before the join for its replay
IN_FORCE_KEPT = 64         # [1] accepted commands kept per command (OPEN, CLOSE, HOLD) for the events
SUPPLY_FOLD = 64           # [1] sample blocks (ticks) kept for the next event's min_supply_pressure, then folded
SEEN_KEPT = 128             # [1] commands remembered per stream, so that a copy through the other reader is
                            #     known (2.6 s of one valve's commands at 3000 rpm, 1.1 s at 7000)
SEEN_STREAMS = 8            # [1] command streams (ecu_epoch) remembered so
MISSING_KEPT = 1024         # [1] sequences of one gap remembered, so that one that comes late is not lost
COMMAND_BURST = 32         # [1] commands a valve accepts at once beyond max_command_rate
SILENT_CYCLES = 2          # [1] engine cycles without a command, the crank turning, that raise ERROR


def _stream_order(kept) -> tuple[int, int]:
    """(ecu_epoch, sequence) of a kept (command, stamp)."""
    return int(getattr(kept[0], 'ecu_epoch', 0)), int(kept[0].sequence)


@dataclass
class Batch:
    """Samples for one ValveState message."""
    first_sample: int
    sample_period: float    # [s]
    samples: np.ndarray     # (n, 8) integrator sample columns (schema.SAMPLE_COLUMN)

    @property
    def stamp(self) -> float:
        return float(self.samples[-1, C_T])


@dataclass
class Log:
    level: int       # OK (info), WARN or ERROR
    text: str
    throttle: float = 0.0   # [s] of wall time between repeats (0: every time)


@dataclass
class Tick:
    """What one crank state produced."""
    joined: bool = False                 # the plant runs on the clock (integrated this tick)
    batch: Batch | None = None
    events: list = field(default_factory=list)    # ValveEventData
    status: PlantStatusData | None = None
    logs: list = field(default_factory=list)      # Log
    alarm: bool = False                  # health changed to ERROR: report at once


@dataclass(frozen=True)
class InForce:
    """An accepted command, for naming in an event the commands that moved the valve."""
    execution_time: float   # when it took effect [s]
    command: int
    target_angle: float     # [rad]
    cycle: int              # [1]
    target_lift: float      # [m]
    sequence: int           # [1]
    ecu_epoch: int          # [ns]


class PlantCore:
    """One valve plant over plain values; see the module docstring."""

    def __init__(self, valve_id: str, params: ValveParams | None = None, sample_decimation: int = 10,
                 fault: str = 'none', bank=None, gas_load: str = 'none', cylinder: CylinderParams | None = None,
                 n_cylinders: int = 4, **settings):
        self.valve_id = valve_id
        self.cylinder, kind, _ = parse_valve_id(valve_id)
        self.decimation = PLANT['sample_decimation'].check(sample_decimation)
        self.settings = {k: p.default for k, p in SETTINGS.items()}
        for k, v in settings.items():
            if k not in SETTINGS:
                raise ParameterError(k, v, 'one of ' + ', '.join(SETTINGS), 'unknown plant setting')
            self.settings[k] = SETTINGS[k].check(v)
        if fault not in FAULTS:
            raise ParameterError('fault', fault, ', '.join(FAULTS))
        self.fault_mode = fault
        self.params = (params or ValveParams()).validate()
        self._on_rail = isinstance(bank, RailBank)  # fed by a supply rail, not by a regulator of its own
        # bank: a model.valve.BankPool (or SharedBank) that integrates this valve with the other
        # plants of the process in one kernel call per tick (plant_container); alone, a Valve
        self.valve = (Valve(self._faulty(self.params), decimation=self.decimation) if bank is None
                      else bank.member(self._faulty(self.params), decimation=self.decimation))
        self._cut_rail_line()
        if fault == 'nonfinite_state':
            self.valve.state[S_PA] = math.nan
        self.gas_load = self._gas_load(gas_load, cylinder, kind, n_cylinders)
        self.crank_motion = None  # the crank state that begins the next step (gas loads)
        self.crank = CrankTrack()
        self.pending: list[np.ndarray] = []
        self.next_publish = self.settings['publish_period']
        self.next_status = 0.0
        self.samples_published = 0
        self.batches = 0
        self.events_published = 0
        # chamber pressures' falls below cavitation_pressure (the paper assumes none), summed over
        # the published actuations, and the actuations that had any (ValveEvent has no field)
        self.cavitation_excursions = 0
        self.actuations_with_cavitation = 0
        self.commands_applied = 0
        self.commands_revised = 0    # commands replaced by a revision before they were applied
        self.missed = 0
        self.rejected_by = dict.fromkeys(REJECT_REASONS, 0)
        self.ignored_stuck = 0
        self.ignored_before_join = 0
        self.crank_states_refused = 0
        self._run = RunGuard()       # when a crank state behind the plant's time starts a new run
        self.commands_received = 0   # commands for this valve that reached on_command
        self.lost_commands = 0       # gaps in the sequence of the stream followed
        self.heard = (0, 0)          # newest (ecu_epoch, sequence) heard for this valve
        self._missing: set = set()   # sequences of that epoch counted lost (the newest MISSING_KEPT of a gap)
        self._tokens = float(COMMAND_BURST)  # rate limit: commands allowed now
        self._tokens_t = 0.0         # plant time of the last refill [s]
        self._reached_t = 0.0        # sim_time of the last status [s]
        self.watchdog_closes = 0
        self.takeovers = 0
        self.stamps: deque = deque(maxlen=RECENT_STAMPS)  # send stamps of the newest commands taken [s]
        self._prev = None            # (ecu_epoch, last sequence, plant time of it) followed before the last takeover
        self._abandoned: deque = deque(maxlen=ABANDONED_KEPT)  # epochs left for their silence
        self._unconfirmed = None     # sequence of the last jump taken, until its successor comes
        self._accepted_t = 0.0       # plant time of the last command taken into the stream followed [s]
        self._notes: list = []       # Log lines of commands, for the next tick
        self.before_join: list = []  # (command, stamp) heard before joining, the newest BEFORE_JOIN_KEPT
        self._seen: dict = {}        # ecu_epoch -> {sequence: (command, times)} heard, the newest SEEN_KEPT
        self.prev_clock = math.nan   # the crank state time before the current one (before joining) [s]
        self.clock_tick = math.inf   # shortest step seen between crank state times (before joining) [s]
        self.epoch = None            # ecu_epoch of the command stream followed
        self.last_seq = -1
        self.joined = False
        self.t_join = 0.0
        self.min_ps = math.inf       # lowest supply pressure since the last event, but _since_event's [Pa]
        self._since_event: list = []  # sample blocks since the last event, not yet in min_ps (_lowest_supply)
        # the commands accepted, per command (an event looks up its OPEN, CLOSE and HOLD each in its own)
        self.commands_in_force: dict[int, deque[InForce]] = {c: deque(maxlen=IN_FORCE_KEPT) for c in Command}
        self.driver = (0.0, Command.CLOSE)  # (execution time, command) of the newest command in force
        self.fault = ''            # the safe state's cause ('' while healthy)
        self.watchdog_fault = ''   # the driver watchdog's last fallback ('' once a command came)
        self.last_heard = 0.0      # plant time when the last command of this valve came [s]
        self.silent = ''           # no command for SILENT_CYCLES engine cycles ('' once one came)

    @property
    def rejected(self) -> int:
        return sum(self.rejected_by.values())

    # configuration ----------------------------------------------------------------
    def _gas_load(self, gas_load: str, cylinder: CylinderParams | None, kind: str, n_cylinders: int) -> bool:
        """The cylinder pressure on the valve head (model.cylinder): 'none', or the combustion
        model of the trace ('wiebe', 'motored', 'trace')."""
        choices = ('none',) + CylinderParams.spec()['combustion']['choices']
        if gas_load not in choices:
            raise ParameterError('gas_load', gas_load, ' or '.join(repr(c) for c in choices))
        CYLINDERS.check(n_cylinders)
        if self.cylinder > n_cylinders:
            raise ParameterError('cylinders', n_cylinders, f'>= {self.cylinder}, the cylinder of {self.valve_id}')
        if gas_load == 'none':
            return False
        c = (cylinder or CylinderParams()).replace(combustion=gas_load).validate()
        self.valve.set_cylinder_trace(pressure_trace(c))
        self.valve.set_gas_load(c.head_area(kind), c.port_pressure(kind), cylinder_offset(self.cylinder, n_cylinders))
        return True

    def _faulty(self, params: ValveParams) -> ValveParams:
        """The parameters the integrator runs with under the injected fault (supply_loss of a
        rail-fed valve: _cut_rail_line)."""
        if self.fault_mode == 'supply_loss' and not self._on_rail:
            return replace(params, supply_pressure=max(0.4 * params.supply_pressure, 1e6))
        if self.fault_mode == 'slow_spool':
            return replace(params, solenoid_force=0.3 * params.solenoid_force)
        return params

    def _cut_rail_line(self) -> None:
        """supply_loss of a rail-fed valve: its supply line cut off from the rail (the rail's
        pressure is not the valve's to lower); any other fault: the line open."""
        if self._on_rail:
            self.valve.set_supply_line(self.fault_mode != 'supply_loss')

    def configure(self, changes: dict, apply: bool = True) -> ValveParams:
        """Check (and with apply, apply) run-time changes: ValveParams fields, fault and
        SETTINGS; ParameterError and nothing changed if any is invalid. Returns the new
        ValveParams; the state carries over."""
        spec = ValveParams.spec()
        fault = changes.get('fault', self.fault_mode)
        if fault not in FAULTS:
            raise ParameterError('fault', fault, ', '.join(FAULTS))
        settings = dict(self.settings)
        for k, v in changes.items():
            if k in SETTINGS:
                settings[k] = SETTINGS[k].check(v)
            elif k not in spec and k != 'fault':
                raise ParameterError(k, v, 'set at start only' if k in ('valve_id', 'sample_decimation')
                                     else 'a ValveParams field, fault or ' + ', '.join(SETTINGS))
        vp = {k: v for k, v in changes.items() if k in spec}
        try:
            new = (ValveParams.from_mapping(vp, base=self.params) if vp else self.params).validate()
        except ParameterError as exc:
            if exc.name in vp or len(vp) != 1:
                raise
            # a valid value that another parameter cannot live with (dt's stability limit): named
            # as the value set, with what it broke
            ((name, value),) = vp.items()
            raise ParameterError(name, value, f'a value with which {exc.name} = {exc.value!r} is within '
                                 f'{exc.allowed}', exc.reason) from None
        if new.dt != self.valve.dt:
            raise ParameterError('dt', new.dt, f'only {self.valve.dt} s at run time',
                                 'the sample grid is fixed at start')
        if apply:
            self.fault_mode, self.settings = fault, settings
            self.next_publish = min(self.next_publish, self.valve.t + settings['publish_period'])
            self.next_status = min(self.next_status, self.valve.t + settings['status_period'])
            self.valve.set_params(self._faulty(new))
            self._cut_rail_line()
            self.params = new
            if fault == 'nonfinite_state':
                self.valve.state[S_PA] = math.nan  # the guard trips on the next step
        return new

    # commands ---------------------------------------------------------------------
    def on_command(self, cmd, stamp: float = math.nan, wall_ns: int | None = None) -> str | None:
        """One SolenoidCommand (or anything with its fields) heard on this valve's cylinder's
        command topic, sent at sim time `stamp` [s]. Returns None if accepted, else one of
        REJECT_REASONS, 'other_valve' (a command for another valve of this cylinder: its plant's,
        neither counted nor refused here), 'before_join' (kept for the join),
        'ignored_before_join', 'duplicate' (a command replayed at the join, or come late through
        one reader, heard again through the other), 'superseded' (came late, behind a later
        command that has taken effect: a missed deadline) or 'stuck_spool'."""
        if cmd.valve_id != self.valve_id:
            return 'other_valve' if self._sibling(cmd.valve_id) else self._reject('unknown_valve')
        return self._heard(cmd, stamp, wall_ns)

    def _sibling(self, valve_id) -> bool:
        """True if valve_id names another valve of this plant's cylinder (a well-formed id)."""
        try:
            return parse_valve_id(valve_id)[0] == self.cylinder
        except (ValueError, TypeError):
            return False

    def _heard(self, cmd, stamp: float, wall_ns: int | None = None) -> str | None:
        """A command of this valve, through either reader: counted once (commands_received), the
        second copy of a command taken (same ecu_epoch, sequence, command and times) is a
        'duplicate'. A different command under a number already heard goes on, to be refused.
        A refused command changes nothing but the counts of commands received and refused."""
        epoch, seq = int(getattr(cmd, 'ecu_epoch', 0)), int(cmd.sequence)
        seen = self._seen.get(epoch)
        if seen is not None and seen.get(seq) == (cmd.command, cmd.execution_time, cmd.target_lift):
            return 'duplicate'
        self.commands_received += 1
        why = self._malformed(cmd, epoch, wall_ns)
        if why:
            return self._reject(why)
        if not self.joined:
            self._remember(cmd, epoch, seq, stamp)
            self._keep(cmd, stamp)
            return 'before_join'
        return self._command(cmd, stamp)

    def _malformed(self, cmd, epoch: int, wall_ns: int | None) -> str | None:
        """The reason a command is refused whatever the plant's state, or None."""
        if not math.isfinite(cmd.execution_time):
            return 'nonfinite_time'
        if cmd.command not in COMMAND_U:
            return 'unknown_command'
        lift = cmd.target_lift
        if not (math.isfinite(lift) and (lift == 0.0 or LIFT_MIN <= lift)):
            return 'bad_target_lift'
        if epoch > (time.time_ns() if wall_ns is None else wall_ns) + EPOCH_SKEW_NS:
            return 'bad_sender'  # no ECU starts in the future
        return None

    def _remember(self, cmd, epoch: int, seq: int, stamp: float):
        """A command taken (kept for the join, or into the stream followed): known, so that its
        copy through the other reader is a duplicate, and its send stamp heard for the join."""
        seen = self._seen.get(epoch)
        if seen is None:  # per stream, so that a flood of another one cannot push this one's out
            seen = self._seen[epoch] = {}
            if len(self._seen) > SEEN_STREAMS:
                del self._seen[min(e for e in self._seen if e != self.epoch and e != epoch)]
        seen[seq] = (cmd.command, cmd.execution_time, cmd.target_lift)
        if len(seen) > SEEN_KEPT:
            del seen[next(iter(seen))]  # the oldest
        if math.isfinite(stamp):  # (whichever reader brought it: the join waits for the stream)
            self.stamps.append(stamp)

    def _command(self, cmd, stamp: float) -> str | None:
        """A well-formed command once joined (or replayed at the join)."""
        t = cmd.execution_time
        if t < self.t_join:
            self.ignored_before_join += 1  # for a time before this plant ran: not for us
            return 'ignored_before_join'
        if t > self.valve.t + self.settings['max_command_horizon']:
            return self._reject('too_far_ahead')
        epoch, seq = int(getattr(cmd, 'ecu_epoch', 0)), int(cmd.sequence)
        how = self._in_stream(epoch, seq)
        if how in REJECT_REASONS:
            return self._reject(how)
        old = None
        sup = int(getattr(cmd, 'supersedes', 0))
        if sup and not (self.fault or self.fault_mode == 'stuck_spool'):
            old = self._superseded(cmd, epoch, seq, sup)
            if isinstance(old, str):
                return self._reject(old)
        # the rate limit (a token bucket on sim time), on the commands that would be taken: a
        # flood's excess is refused here, before any change, and a flood of refused commands
        # costs the stream followed nothing
        now = self.valve.t
        if now > self._tokens_t:
            self._tokens = min(float(COMMAND_BURST),
                               self._tokens + (now - self._tokens_t) * self.settings['max_command_rate'])
            self._tokens_t = now
        if self._tokens < 1.0:
            return self._reject('rate_limited')
        self._tokens -= 1.0
        # of the stream followed from here on: heard (the lockstep's handshake), numbered
        self._remember(cmd, epoch, seq, stamp)
        self._follow(how, epoch, seq)
        if self.fault and cmd.command != Command.CLOSE:
            return self._reject('valve_fault')
        if how in ('late', 'again'):
            # its time passed and a later command has taken effect since: applying it would undo that one
            if t < self.valve.t and any(t < c.execution_time <= self.valve.t
                                        for kept in self.commands_in_force.values() for c in kept):
                self.missed += 1
                return 'superseded'
        return self._apply(cmd, t, epoch, old)

    def _superseded(self, cmd, epoch: int, seq: int, sup: int) -> InForce | str:
        """The command in force that a revision of (epoch, seq) naming sequence sup replaces,
        or why it is refused: unknown_superseded (no such command of this stream in force, of the
        same command, before this one), superseded_applied (it has taken effect already)."""
        if sup >= seq:
            return 'unknown_superseded'
        for c in reversed(self.commands_in_force[cmd.command]):  # (one of another command: unknown as well)
            if c.ecu_epoch == epoch and c.sequence == sup:
                return c if self.valve.queued(c.execution_time, COMMAND_U[c.command]) else 'superseded_applied'
        return 'unknown_superseded'

    def _jump_allowed(self, since: float) -> float:
        """The largest step of sequence a stream can have made since plant time `since`: the
        commands the rate limit lets through in that time (a gap of lost commands, however long
        the stream was cut off, is no larger; a stray number far ahead is)."""
        return COMMAND_BURST + max(0.0, self.valve.t - since) * self.settings['max_command_rate']

    def engine_cycle(self) -> float:
        """One engine cycle at the newest crank speed [s] (driver_watchdog while it stands)."""
        s = self.crank.latest
        return CYCLE / s.speed if s is not None and s.speed > 1.0 else self.settings['driver_watchdog']

    def _in_stream(self, epoch: int, seq: int) -> str:
        """How a command of (epoch, seq) stands to the stream followed: 'first' (none followed),
        'takeover' (a later epoch), 'fallback' (the stream followed before the last takeover, the
        new one silent for an engine cycle), 'next' (a later sequence), 'late' (one counted lost,
        come after all), 'again' (another command under the number of a jump not yet followed by
        its successor), or the reason it is refused."""
        if self.epoch is None or epoch > self.epoch:
            if epoch in self._abandoned:
                return 'stale_sender'  # a stream left because it fell silent while another sent
            return 'first' if self.epoch is None else 'takeover'
        if epoch < self.epoch:
            prev = self._prev
            if (prev is not None and epoch == prev[0] and self.valve.t - self._accepted_t > self.engine_cycle()
                    and prev[1] < seq <= prev[1] + self._jump_allowed(prev[2])):
                return 'fallback'
            return 'stale_sender'
        if seq <= self.last_seq:
            if seq in self._missing:
                return 'late'
            # a second command under the number a jump took, its successor not yet heard: one of
            # the two is a stray's (an ECU numbers each command once), and this one comes with
            # the stream that filled the gap below it
            return 'again' if seq == self._unconfirmed else 'out_of_order'
        if seq - self.last_seq > self._jump_allowed(self._accepted_t):
            return 'sequence_jump'
        return 'next'

    def _follow(self, how: str, epoch: int, seq: int):
        """A command taken into the stream followed: its numbering (a gap in the sequence is
        commands lost on the way; the ECU numbers each valve's commands 1, 2, 3, ...)."""
        if how == 'late':  # counted lost, and come after all (behind later ones: the other reader, or a repair)
            self._missing.discard(seq)
            self.lost_commands -= 1
            return
        if how == 'again':
            self._unconfirmed = None
            return
        self._unconfirmed = None
        if how == 'next':
            last = self.last_seq
            if seq > last + 1:
                self._unconfirmed = seq  # a jump, until its successor comes
            self.lost_commands += seq - last - 1
            self._missing.update(range(max(last + 1, seq - MISSING_KEPT), seq))
            if len(self._missing) > 2 * MISSING_KEPT:  # (trimmed seldom)
                self._missing = {s for s in self._missing if s >= seq - MISSING_KEPT}
        else:
            old = self.epoch
            if how == 'takeover':
                self.takeovers += 1
                self._prev = (old, self.last_seq, self._accepted_t)
                self._note(ERROR, f'{self.valve_id}: command stream taken over: ecu_epoch {epoch} replaces '
                                  f'{old} at t = {self.valve.t:.6f} s ({self.takeovers} takeovers; a restarted '
                                  'ECU, or a second sender on this valve\'s topic)')
            elif how == 'fallback':
                self._abandoned.append(old)
                self._prev = None
                self._note(ERROR, f'{self.valve_id}: command stream ecu_epoch {old} silent for '
                                  f'{self.valve.t - self._accepted_t:.4f} s while ecu_epoch {epoch} still sends: '
                                  f'back to ecu_epoch {epoch} (epoch {old} refused from now on)')
            self.epoch = epoch
            self._missing.clear()
        self.last_seq = seq
        self.heard = (epoch, seq)
        self._accepted_t = self.valve.t

    def _note(self, level: int, text: str):
        """A log line for the next tick (commands have no Tick of their own)."""
        if len(self._notes) < NOTES_KEPT:
            self._notes.append(Log(level, text, 1.0))

    def _apply(self, cmd, t: float, epoch: int, old: InForce | None = None) -> str | None:
        """An accepted command into the valve's queue at its time (at once if it has passed: a
        missed deadline); old: the queued command it replaces (a revision), taken out first."""
        self.watchdog_fault = self.silent = ''
        self.last_heard = self.valve.t
        if self.fault_mode == 'stuck_spool':
            self.ignored_stuck += 1
            return 'stuck_spool'
        if old is not None:
            self.valve.withdraw(old.execution_time, COMMAND_U[old.command])
            self.commands_in_force[old.command].remove(old)
            self.commands_revised += 1
            self.commands_applied -= 1  # (it will not take effect)
            if self.driver == (old.execution_time, old.command):
                newest = max((c for kept in self.commands_in_force.values() for c in kept),
                             key=lambda c: c.execution_time, default=None)
                self.driver = ((newest.execution_time, Command(newest.command)) if newest is not None
                               else (self.t_join, Command.CLOSE))
        if t < self.valve.t:
            self.missed += 1
            t = self.valve.t
        self.valve.command(t, COMMAND_U[cmd.command])
        self.commands_applied += 1
        if t >= self.driver[0]:
            self.driver = (t, Command(cmd.command))
        # the time the command took effect (later than asked when it came late): events give it
        # as their command time, so that the ECU learns the hydraulic delay, not the lateness
        self.commands_in_force[cmd.command].append(InForce(t, cmd.command, cmd.target_angle, cmd.cycle, cmd.target_lift,
                                              int(cmd.sequence), epoch))
        return None

    def _keep(self, cmd, stamp: float):
        """Keep a command heard before the join for its replay (its copy through the other reader
        is a duplicate: _heard)."""
        self.before_join.append((cmd, stamp))  # replayed at the join
        if len(self.before_join) > BEFORE_JOIN_KEPT:  # the newest of the stream stay
            self.before_join.remove(min(self.before_join, key=_stream_order))

    def on_history(self, cmd, stamp: float = math.nan):
        """A command from the sender's history (TRANSIENT_LOCAL), for a plant that starts or
        restarts while the engine runs: one sent before this plant's reader matched the writer.
        Kept for the join like any command heard before it. The history reader hears the live
        commands as well: whichever reader brings a command first is the one it is taken from
        (a reliable reader that matched the writer late holds its samples back for a while),
        the other copy is a duplicate (_heard). Returns 'not_ours' or as on_command."""
        if cmd.valve_id != self.valve_id:
            return 'not_ours'
        return self._heard(cmd, stamp)

    def _reject(self, reason: str) -> str:
        self.rejected_by[reason] += 1
        return reason

    # clock ------------------------------------------------------------------------
    def on_crank(self, t: float, angle: float = 0.0, speed: float = 0.0, setpoint: float = 0.0,
                 gate: str | None = None, acceleration: float = 0.0, wall: float | None = None) -> Tick:
        """One crank state at sim time t [s] (angle [rad], speed and set point [rad/s],
        acceleration [rad/s^2]); gate: why the plant's listeners are not all there yet (None:
        they are, or no gate); wall: its arrival time [s, monotonic] (default: now). Integrates
        up to t once joined."""
        out = self._on_crank(t, angle, speed, setpoint, gate, acceleration,
                             time.monotonic() if wall is None else wall)
        if self._notes:  # (what the commands since the last tick have to say)
            out.logs[:0] = self._notes
            out.alarm = out.alarm or any(n.level == ERROR for n in self._notes)
            self._notes = []
        return out

    def _on_crank(self, t, angle, speed, setpoint, gate, acceleration, wall) -> Tick:
        out = Tick()
        if not math.isfinite(t):
            self.crank_states_refused += 1
            return out
        if self.joined and self.crank.states and t == self.crank.states[-1].t:
            self._run.alive(wall)
            out.status = self.status_now()  # the same state again (a waiting lockstep crank): answer only
            return out
        fresh = None
        step = self.settings['max_crank_step']
        if self.joined and (t < self.valve.t - self.valve.dt or t - self.valve.t > step):
            if self._run.repeat(t):  # a refused state sent again (a waiting lockstep crank): refused already
                out.status = self._status_data(self.valve.t, force=True)
                return out
            fresh = self._run.other(t, wall, step)
            if fresh is None:  # a stray, or a restarted or run-on clock not yet confirmed (RunGuard)
                self.crank_states_refused += 1
                where = ('behind the plant time' if t < self.valve.t else
                         f'{t - self.valve.t:.6g} s ahead of the plant (limit max_crank_step {step} s) at')
                out.logs.append(Log(WARN, f'{self.valve_id}: crank state refused: t = {t:.6g} s is {where} '
                                          f'{self.valve.t:.6g} s (another clock is followed after '
                                          f'{NEW_RUN_STATES} such states in a row and {RESTART_SILENCE} s of wall '
                                          f'time without the running clock); {self.crank_states_refused} refused',
                                    1.0))
                out.status = self._status_data(self.valve.t, force=True)
                return out
            # a new run (the crank restarted) or a clock that ran on without this plant (left out
            # of a lockstep, or its process stalled): join it afresh, at rest
            self._new_run(out, t, '' if t < self.valve.t else
                          f'the clock ran {t - self.valve.t:.3f} s ahead of the plant: joining it afresh at rest')
            self.prev_clock = fresh
        self.crank.add(t, angle, speed, acceleration, setpoint)
        if not self._begin(out, t, gate, fresh is not None):
            return out
        out.joined = True
        self._run.alive(wall)
        was_error = self._in_error()
        self._driver_watchdog(out, t)
        self._silence(out, t, speed)
        if self.gas_load:  # the crank turns from the previous state to this one within the step
            self.valve.set_crank(*(self.crank_motion or (t, angle, speed, acceleration)))
            self.crank_motion = (t, angle, speed, acceleration)
        try:
            adv = self.valve.advance_to(t)
        except IntegrationError as exc:
            self._safe_state(out, str(exc))
            adv = self.valve.advance_to(t)  # from the safe state up to the clock
        if len(adv.samples):
            self.pending.append(adv.samples)
            self._since_event.append(adv.samples)
            if len(self._since_event) >= SUPPLY_FOLD:
                self._lowest_supply()
        out.events = [self._event(e) for e in adv.events]
        if self.valve.t >= self.next_publish - 1e-12:
            out.batch = self.take_batch()
            while self.next_publish <= self.valve.t + 1e-12:
                self.next_publish += self.settings['publish_period']
        out.status = self._status_data(t)
        out.alarm = out.alarm or (not was_error and self._in_error())
        return out

    def _new_run(self, out: Tick, t: float, why: str = ''):
        self.crank_motion = None
        out.logs.append(Log(WARN if why else OK, f'{self.valve_id}: {why}' if why else
                            f'{self.valve_id}: the clock went back to t = {t:.6f} s: joining the new run at rest'))
        self.joined = False
        self.prev_clock = math.nan
        self.valve.jump_to(t)
        self.valve.reset()
        self.t_join = self.valve.t
        self.next_publish = self.valve.t + self.settings['publish_period']
        self.next_status = self.valve.t
        for kept in self.commands_in_force.values():
            kept.clear()
        self.driver = (0.0, Command.CLOSE)
        self.epoch, self.last_seq = None, -1
        self._prev = self._unconfirmed = None
        self.stamps.clear()
        # what counts in plant time starts again with the new clock (the rate budget refilled
        # only once the new clock passed the old one's time)
        self._tokens, self._tokens_t = float(COMMAND_BURST), self.valve.t
        self._accepted_t = self.last_heard = self.valve.t

    def _begin(self, out: Tick, t: float, gate: str | None, fresh: bool = False) -> bool:
        """False while the plant waits to join; fresh: a new run confirmed by RunGuard, joined at
        once from prev_clock (the ECU follows the same crank: no stream of it is held back)."""
        if self.joined:
            return True
        step = self.settings['max_crank_step']
        if 0.0 < t - self.prev_clock <= step:  # (a stray stamp far ahead is no clock tick)
            self.clock_tick = min(self.clock_tick, t - self.prev_clock)
        t_prev, self.prev_clock = self.prev_clock, t
        if gate:
            out.logs.append(Log(OK, f'{self.valve_id}: waiting to join until its topics are heard: {gate}', 2.0))
            return False  # not yet heard: do not join (the lockstep goes on without this plant)
        # (joined at t_prev, integrated up to t: a step of at most max_crank_step, as once joined)
        if t > 0.0 and not fresh and not (0.0 < t - t_prev < 1.5 * self.clock_tick and t - t_prev <= step
                                          and self.streams_agree(t)):
            out.logs.append(Log(OK, f'{self.valve_id}: waiting to join the running clock (t = {t:.4f} s) '
                                    'until its command and crank streams agree with it', 2.0))
            return False
        self.joined = True
        if t > 0.0:  # started (or restarted) while the engine runs: join at rest, at the
            # previous clock time, so that a command due within this tick is not missed
            self.valve.jump_to(t_prev)
            self.t_join = self.valve.t
            self.driver = (self.t_join, Command.CLOSE)
            self.next_publish = self.valve.t + self.settings['publish_period']
            out.logs.append(Log(OK, f'{self.valve_id}: joined the running clock at t = {self.t_join:.6f} s'))
        # in stream order (the writer's history can come after the live commands)
        for cmd, stamp in sorted(self.before_join, key=_stream_order):
            self._command(cmd, stamp)
        self.before_join.clear()
        return True

    def streams_agree(self, t: float) -> bool:
        """True when the valve's command stream and the crank states agree: one of the newest
        commands taken (RECENT_STAMPS, through either reader) was sent within two clock ticks
        (the shortest step seen between crank states) of t, the time of the crank state in
        hand: neither stream is held back. (Not the newest stamp ever heard: one stray stamp
        far ahead would keep the plant from joining for good.)"""
        limit = 2.0 * self.clock_tick + 1e-9
        return any(abs(s - t) <= limit for s in self.stamps)

    def _driver_watchdog(self, out: Tick, t: float):
        """CLOSE at driver_watchdog after the last OPEN or HOLD in force, if no command came."""
        t_cmd, command = self.driver
        limit = self.settings['driver_watchdog']
        if command == Command.CLOSE or t <= t_cmd + limit or self.fault_mode == 'stuck_spool':
            return
        t_close = max(t_cmd + limit, self.valve.t)
        self.valve.command(t_close, COMMAND_U[Command.CLOSE])
        self.driver = (t_close, Command.CLOSE)
        self.watchdog_closes += 1
        self.watchdog_fault = (f'driver watchdog: no command for {limit} s after the {command.name} at '
                               f'{t_cmd:.6f} s; CLOSE applied at {t_close:.6f} s (ECU silent)')
        out.logs.append(Log(ERROR, f'{self.valve_id}: {self.watchdog_fault}'))
        out.alarm = True

    def _silence(self, out: Tick, t: float, speed: float):
        """ERROR when the crank turns and no command has come for SILENT_CYCLES engine cycles
        (the ECU dead or cut off, whether or not the valve was open)."""
        if self.silent or speed <= 1.0 or self.fault_mode == 'stuck_spool':
            return
        limit = SILENT_CYCLES * CYCLE / speed
        if t - max(self.last_heard, self.t_join) > limit:
            self.silent = (f'no command for {t - max(self.last_heard, self.t_join):.3f} s ({SILENT_CYCLES} engine '
                           f'cycles at {rad_s_to_rpm(speed):.0f} rpm): ECU silent')
            out.logs.append(Log(ERROR, f'{self.valve_id}: {self.silent}'))
            out.alarm = True

    def _safe_state(self, out: Tick, cause: str):
        """Numerical guard tripped: the valve at rest on its seat, spool held at CLOSE; ERROR."""
        self.fault = f'numerical guard: {cause}; valve in safe state (seated, CLOSE held)'
        self.valve.reset()
        self.driver = (self.valve.t, Command.CLOSE)
        out.logs.append(Log(ERROR, f'{self.valve_id}: {self.fault}'))
        out.alarm = True

    # outputs ----------------------------------------------------------------------
    def take_batch(self) -> Batch | None:
        """The samples not yet published, as one batch (None if there are none)."""
        if not self.pending:
            return None
        s = np.concatenate(self.pending)
        self.pending = []
        b = Batch(self.samples_published, self.params.dt * self.decimation, s)
        self.samples_published += len(s)
        self.batches += 1
        return b

    def in_force(self, command: int, t: float, after: InForce | None = None) -> InForce | None:
        """The last accepted `command` due at or before sim time t (and, with `after`, of its
        epoch and not before it), or None. Commands arrive up to lead_time ahead: at 7000 rpm
        the next cycle's OPEN is heard before the current actuation has seated, so the newest
        one heard is not the one that moved the valve."""
        for c in reversed(self.commands_in_force[command]):
            if c.execution_time <= t + 1e-12:
                if after is not None and (c.ecu_epoch != after.ecu_epoch
                                          or c.execution_time < after.execution_time):
                    return None
                return c
        return None

    def _event(self, e: dict) -> ValveEventData:
        t_end = e['t_close'] if math.isfinite(e['t_close']) else e['t_seat']
        o = self.in_force(Command.OPEN, e['t_liftoff'])
        c = self.in_force(Command.CLOSE, t_end, after=o)
        h = self.in_force(Command.HOLD, t_end, after=o) if o is not None else None
        lift = o.target_lift if o is not None and o.target_lift > 0 else self.params.valve_stroke
        lowest = self._lowest_supply()
        ev = ValveEventData(
            valve_id=self.valve_id, cycle=int(o.cycle) if o else 0,
            ecu_epoch=(o or c).ecu_epoch if (o or c) else 0,
            open_sequence=o.sequence if o else 0, close_sequence=c.sequence if c else 0,
            hold_sequence=h.sequence if h else 0,
            open_command_time=o.execution_time if o else math.nan,
            close_command_time=c.execution_time if c else math.nan,
            opening_time=e['t_open'], closing_time=e['t_close'], seating_time=e['t_seat'],
            opening_angle=self.crank.angle_at(e['t_open']) if math.isfinite(e['t_open']) else math.nan,
            closing_angle=self.crank.angle_at(e['t_close']) if math.isfinite(e['t_close']) else math.nan,
            target_opening_angle=o.target_angle if o else math.nan,
            target_closing_angle=c.target_angle if c else math.nan,
            timing_threshold=self.params.timing_lift_threshold, target_lift=lift, peak_lift=e['peak_lift'],
            peak_velocity=e['peak_velocity'], seating_velocity=e['seating_velocity'],
            time_area=e['time_area'], supply_energy=e['supply_energy'],
            min_supply_pressure=lowest if math.isfinite(lowest) else math.nan,
            cavitation_count=min(int(e.get('cavitation_count', 0)), 2**32 - 1))
        self.events_published += 1
        n_cav = ev.cavitation_count
        self.cavitation_excursions += n_cav
        self.actuations_with_cavitation += 1 if n_cav else 0
        self.min_ps = math.inf
        return ev

    def _lowest_supply(self) -> float:
        """The lowest supply pressure [Pa] of the samples since the last event (min_ps, with the
        sample blocks kept since folded into it): one reduction an event (or SUPPLY_FOLD ticks),
        not one a tick."""
        if self._since_event:
            self.min_ps = min(self.min_ps, float(np.concatenate(self._since_event)[:, C_PS].min()))
            self._since_event.clear()
        return self.min_ps

    def _status_data(self, t: float, force: bool = False) -> PlantStatusData | None:
        period = self.settings['status_period']
        if period > 0.0 and not force:
            if t < self.next_status:
                return None
            self.next_status = t + period
        # lockstep: the plant has reached the clock when it sits on the last grid point before it
        reached = self._reached_t = t if t - self.valve.t < self.valve.dt else self.valve.t
        return PlantStatusData(valve_id=self.valve_id, sim_time=reached,
                               samples_published=self.samples_published, batches_published=self.batches,
                               events_published=self.events_published, commands_applied=self.commands_applied,
                               missed_deadlines=self.missed, rejected_commands=self.rejected,
                               commands_received=self.commands_received, lost_commands=self.lost_commands,
                               ecu_epoch=self.heard[0], last_sequence=self.heard[1],
                               level=self._level(), message=self.message())

    def status_now(self) -> PlantStatusData | None:
        """A PlantStatus at the time already reported (None before the join): sent after a
        command in lockstep, so that the crank sees at once what the plant has heard."""
        return self._status_data(self._reached_t, force=True) if self.joined else None

    def _in_error(self) -> bool:
        """The plant's health is ERROR (_level's first case, without its counts)."""
        return bool(self.fault or self.watchdog_fault or self.silent)

    def _level(self) -> int:
        if self._in_error():
            return ERROR
        return WARN if (self.missed or self.rejected or self.crank_states_refused or self.lost_commands
                        or self.fault_mode != 'none') else OK

    def message(self) -> str:
        if self.fault:
            return self.fault
        parts = [f for f in (self.watchdog_fault, self.silent) if f]
        if self.fault_mode != 'none':
            parts.append(f'injected fault {self.fault_mode}')
        if self.missed:
            parts.append(f'{self.missed} missed deadlines')
        if self.rejected:
            parts.append(f'{self.rejected} rejected commands (' + ', '.join(
                f'{k} {v}' for k, v in self.rejected_by.items() if v) + ')')
        if self.crank_states_refused:
            parts.append(f'{self.crank_states_refused} crank states refused')
        if self.lost_commands:
            parts.append(f'{self.lost_commands} lost commands (gaps in the command sequence)')
        return '; '.join(parts) or 'ok'

    def health(self) -> tuple[int, str, list[tuple[str, str]]]:
        """(level, message, [(key, value)]) for hvts/plant/<valve_id> on /diagnostics."""
        values = [('sim_time', f'{self.valve.t:.6f}'), ('missed_deadlines', self.missed),
                  ('rejected_commands', self.rejected), ('commands_received', self.commands_received),
                  ('lost_commands', self.lost_commands), ('commands_revised', self.commands_revised),
                  *((f'rejected_{k}', v) for k, v in self.rejected_by.items()),
                  ('commands_ignored_stuck_spool', self.ignored_stuck),
                  ('commands_ignored_before_join', self.ignored_before_join),
                  ('crank_states_refused', self.crank_states_refused),
                  ('driver_watchdog_closes', self.watchdog_closes),
                  ('command_stream_takeovers', self.takeovers),
                  ('ecu_epoch', self.epoch if self.epoch is not None else 'none'),
                  ('fault', self.fault_mode), ('samples_published', self.samples_published),
                  ('events_published', self.events_published),
                  ('cavitation_excursions', self.cavitation_excursions),
                  ('actuations_with_cavitation', self.actuations_with_cavitation)]
        return self._level(), self.message(), [(k, str(v)) for k, v in values]
