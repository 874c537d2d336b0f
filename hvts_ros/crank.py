"""The crank's logic without ROS: the tick integration and speed ramp, the start gate, the
lockstep handshake and the real-time pacing (nodes/crank_node.py is its adapter).

CrankCore takes plain inputs (the wall time `now` [s, monotonic], the plants' and the ECU's
reports as numbers) and gives plain outputs: the crank states to publish (CrankTick), whether
the current one goes out again, and the lines to log. It promises:

* Time: sim time = k * tick exactly (k whole ticks). Each tick the speed moves toward the set
  point by engine.crank_speed_step (a ramp of `ramp` rpm/s) and the angle integrates the speed
  with the trapezoidal rule; a 720 deg wrap starts the next cycle, whose start time is the
  crossing interpolated at the new speed. A tick carries its acceleration: the ramp the next
  tick makes as the set point stands.
* Start gate (both modes): t = 0 is held until n_plants plants have reported, the ECU has (if
  waited for) and the crank state has gate_subscribers subscriptions; meanwhile t = 0 goes out
  again every REPEAT_AFTER, with a WARN every GATE_WARN_AFTER of what is missing.
* Lockstep: the next tick goes out once every participant has reached the current one (a plant
  by its PlantStatus sim_time, the ECU by ecu_reached or EcuProgress) and, with the project's
  ECU, once every command the ECU sent has reached its plant and every event the plants
  published has reached the ECU (_undelivered: deterministic by construction; a plant that joins
  a running engine need not hear the commands sent before its first report, one that joins at the
  start gate every command of the run: _delivery_base). A participant
  silent for lockstep_timeout of wall time is left out (WARN) until it reports again (INFO); a
  tick that waits REPEAT_AFTER goes out again with the same stamp. Up to LOCKSTEP_BURST ticks
  per timer call when everyone keeps up.
* Real time: the sim time due at wall time now is t0 + (now - wall0) * rtf; a tick that comes
  more than one tick late is an overrun (counted; WARN at most once a second) and the clock
  catches up in one call (at most CATCH_UP ticks). The timer calls come once a tick: a call up to
  EARLY of a tick before its tick's due time moves the origin back to it (the timer's latency at
  the origin was larger), so that the ticks fall due at the calls with the least latency seen
  and a call up to a tick late still sends its tick within a tick.
* A pause of this process itself (the timer silent for more than half the lockstep timeout)
  is no evidence against the plants: the current tick's wait restarts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from .engine import CYCLE, crank_speed_step, rpm_to_rad_s
from .parameters import CRANK, MODES  # noqa: F401 (CRANK: crank_node's parameters, CrankCore's arguments)

# [s] of wall time at the start gate before a WARN (then as often): a crank started with the other
# nodes waits there for their start-up (a plant_container of 16 plants and the recorder's discovery:
# 4.4 s on an idle 2-core host)
GATE_WARN_AFTER = 10.0
# [s] of wall time a lockstep tick waits before its crank state goes out again (the same stamp;
# the plants and the ECU answer a repeat with their status and act on the state once). A reliable
# sample lost on the way is otherwise repaired only at the writer's next heartbeat (seconds in
# Fast DDS) or when the next sample shows the gap, which the handshake holds back.
REPEAT_AFTER = 0.1
LOCKSTEP_BURST = 64  # ticks at most per timer call in lockstep
LOCKSTEP_POLL = 0.005  # [s] of wall time between lockstep timer calls (each report calls on_timer too)
CATCH_UP = 1000      # ticks at most per timer call in real time
EARLY = 0.25         # [1] of a tick: a real-time call this much or less before a tick's due time moves the origin
BEHIND_LOG_PERIOD = 1.0  # [s] of wall time between WARN lines of a crank falling behind

INFO, WARN = 'info', 'warn'


@dataclass(frozen=True)
class CrankTick:
    """One crank state (the fields of hvts_msgs/CrankState, SI units)."""
    t: float               # sim time [s]
    angle: float           # crank angle in the cycle [rad], 0 <= angle < 4 pi
    speed: float           # [rad/s]
    speed_setpoint: float  # [rad/s]
    acceleration: float    # [rad/s^2]
    cycle: int             # completed cycles [1]
    cycle_start: float     # sim time at which the cycle began [s]
    crank_signal: bool


@dataclass
class TimerOut:
    """What one timer call asks of the node."""
    ticks: list = field(default_factory=list)  # new crank states, in order
    repeat: bool = False    # the current crank state goes out again (same stamp)
    logs: list = field(default_factory=list)   # (level, text)
    finished_now: bool = False  # stop_after_cycles reached in this call (once)


class CrankCore:
    def __init__(self, rpm: float = 3000.0, ramp: float = 2000.0, mode: str = 'lockstep', rtf: float = 1.0,
                 tick: float = 0.005, n_plants: int = 0, lockstep_ecu: bool = True, lockstep_timeout: float = 3.0,
                 gate_subscribers: int = 0, stop_after_cycles: int = 0, crank_signal: bool = True,
                 now: float = 0.0, topic: str = 'crank_state'):
        """Parameters as crank_node's (SI units; rpm and ramp in rpm, rpm/s); now: wall time of the
        start [s]; topic: the crank state topic's name, for the lines logged."""
        CRANK['mode'].check(mode)
        self.mode, self.topic = mode, topic
        self.rpm, self.ramp, self.rtf, self.tick = float(rpm), float(ramp), float(rtf), float(tick)
        self.n_plants, self.lockstep_ecu = int(n_plants), bool(lockstep_ecu)
        self.lockstep_timeout = float(lockstep_timeout)
        self.gate_subscribers, self.stop_after_cycles = int(gate_subscribers), int(stop_after_cycles)
        self.crank_signal = bool(crank_signal)
        self.k = 0  # tick counter: sim time = k * tick (exact)
        self.angle = 0.0
        self.speed = rpm_to_rad_s(self.rpm)
        self.cycle = 0
        self.cycle_start = 0.0
        self.overruns = 0
        self.stopped = False
        # the handshake: who has reached which sim time, and what was delivered
        self.plant_time: dict[str, float] = {}  # participant ('ecu' or a valve) -> sim time reached [s]
        self.plant_wall: dict[str, float] = {}  # participant -> wall time of its last report [s]
        self.plant_seen: dict[str, tuple] = {}  # valve -> (ecu_epoch, last_sequence, events, commands received)
        # (ecu_epoch, {valve: commands sent}, {valve: events taken in}, {valve: commands sent
        # before the run} or None: not reported)
        self.ecu_progress = None
        self.delivery_base: dict[str, tuple[int, int]] = {}  # valve -> (commands sent, event offset) at its join
        self.dropped: set[str] = set()
        self.gate_open = False
        self.wall0 = None  # (wall time, sim time) the real-time pacing counts from
        self._logs: list = []
        self._last_timer = self.tick_wall = self._last_repeat = now
        self.gate_since = self._gate_warned = now
        self._behind_logged = -math.inf
        self._finished_reported = False

    # --- time
    @property
    def t(self) -> float:
        return self.k * self.tick

    def state(self) -> CrankTick:
        return CrankTick(self.t, self.angle, self.speed, rpm_to_rad_s(self.rpm), self._speed_step() / self.tick,
                         self.cycle, self.cycle_start, self.crank_signal)

    def _speed_step(self) -> float:
        """The speed change of the next tick [rad/s]."""
        return crank_speed_step(self.speed, rpm_to_rad_s(self.rpm), rpm_to_rad_s(self.ramp), self.tick)

    def step(self, now: float) -> CrankTick:
        """Advance one tick; the new state."""
        w0 = self.speed
        self.speed = w0 + self._speed_step()
        self.angle += 0.5 * (w0 + self.speed) * self.tick
        self.k += 1
        if self.angle >= CYCLE:
            self.angle -= CYCLE
            self.cycle += 1
            self.cycle_start = self.t - self.angle / max(self.speed, 1e-9)
        self.tick_wall = now
        return self.state()

    def done(self) -> bool:
        return self.stopped or bool(self.stop_after_cycles and self.cycle >= self.stop_after_cycles)

    def set_rtf(self, rtf: float):
        self.rtf = float(rtf)
        self.wall0 = None  # the pacing counts from the change

    def set_stop_after_cycles(self, n: int):
        self.stop_after_cycles = int(n)
        self._finished_reported = False

    def timer_period(self) -> float:
        """Wall time between timer calls [s]: LOCKSTEP_POLL in lockstep, where the node also calls
        on_timer after each report it takes in (a tick goes out as soon as the last report it
        waits for is in, the timer serves the start gate's subscriber count, the repeats and the
        timeouts); once a tick in real time (the pacing follows the calls' phase: on_timer)."""
        return LOCKSTEP_POLL if self.mode == 'lockstep' else self.tick / self.rtf

    # --- reports
    def on_status(self, vid: str, sim_time: float, ecu_epoch: int, last_sequence: int, events_published: int,
                  commands_received: int, now: float):
        """A plant's PlantStatus."""
        seen = (ecu_epoch, last_sequence, events_published, commands_received)
        old = self.plant_seen.get(vid)
        self.plant_seen[vid] = seen
        if old is None or vid in self.dropped or seen[2] < old[2] or seen[3] < old[3]:
            self._delivery_base(vid)  # a plant new to the handshake, back in it, or restarted
        self._reached(vid, sim_time, now)

    def on_ecu_reached(self, t: float, now: float):
        """An ECU of your own reports the stamp of the crank state it has acted on."""
        self._reached('ecu', t, now)

    def on_progress(self, ecu_epoch: int, valve_ids, commands_sent, events_received, t: float, now: float,
                    commands_before_run=()):
        """The project's ECU: the crank state acted on (t), commands sent and events taken in per valve,
        and the commands it had sent before the current run (empty: not reported)."""
        epoch = self.ecu_progress[0] if self.ecu_progress else None
        before = dict(zip(valve_ids, commands_before_run)) if len(commands_before_run) == len(valve_ids) else None
        self.ecu_progress = (ecu_epoch, dict(zip(valve_ids, commands_sent)), dict(zip(valve_ids, events_received)),
                             before)
        if ecu_epoch != epoch or 'ecu' in self.dropped:  # a new ECU: count from here
            for vid in self.plant_seen:
                self._delivery_base(vid)
        self._reached('ecu', t, now)

    def _delivery_base(self, vid):
        """What a plant that joins the handshake (or an ECU that does) need not wait for: the
        commands sent before it (a plant that joins a running engine never hears those; one that
        joins at the start gate, k = 0, hears every command of the run: only those the ECU sent
        before the run, if it reports them), and the difference of the event counts (each process
        counts from its own start)."""
        _, sent, got, before = self.ecu_progress if self.ecu_progress else (None, {}, {}, None)
        excused = before.get(vid, 0) if self.k == 0 and before is not None else sent.get(vid, 0)
        self.delivery_base[vid] = (excused, self.plant_seen[vid][2] - got.get(vid, 0))

    def _reached(self, who, t, now):
        self.plant_time[who] = t
        self.plant_wall[who] = now
        if who in self.dropped:
            self.dropped.discard(who)
            self._logs.append((INFO, f'{who} reports again: back in the lockstep'))

    # --- the handshake
    def waiting_for_ecu(self) -> bool:
        return self.lockstep_ecu and self.crank_signal and self.mode == 'lockstep'

    def _undelivered(self) -> list[str]:
        """Lockstep participants that have reached the tick but not yet everything sent to them:
        a plant that has not heard every command the ECU has sent it (its newest (ecu_epoch,
        sequence) against the ECU's commands_sent), the ECU if it has not taken in every event
        the plants have published."""
        if self.ecu_progress is None or not self.waiting_for_ecu() or 'ecu' in self.dropped:
            return []
        epoch, sent, got, _ = self.ecu_progress
        out = []
        for vid, (p_epoch, p_seq, p_events, _) in self.plant_seen.items():
            if vid in self.dropped:
                continue
            base_cmd, base_ev = self.delivery_base.get(vid, (0, 0))
            n = sent.get(vid, 0)
            # a plant that follows a later stream than this ECU's (a takeover) waits for none of it
            heard = p_seq >= n if p_epoch == epoch else p_epoch > epoch or n <= base_cmd
            if not heard:
                out.append(vid)
            elif vid in got and p_events - got[vid] > base_ev and 'ecu' not in out:
                out.append('ecu')
        return out

    def caught_up(self, now: float) -> bool:
        """Every lockstep participant at the current tick with all that was sent to it (those
        left out aside); a participant that has kept the tick waiting for lockstep_timeout is
        left out."""
        n_ecu = 'ecu' in self.plant_time
        if len(self.plant_time) - n_ecu < self.n_plants:
            return False
        if self.waiting_for_ecu() and not n_ecu:
            return False
        t = self.t - 1e-12
        behind = [k for k, v in self.plant_time.items() if v < t and (k != 'ecu' or self.waiting_for_ecu())]
        if all(k in self.dropped for k in behind):  # the others at the tick: has all they were sent arrived?
            behind += self._undelivered()
        if not behind:
            return True
        waited = now - self.tick_wall  # how long this tick has been waiting
        for k in behind:
            if k not in self.dropped and waited > self.lockstep_timeout:
                self.dropped.add(k)
                self._logs.append((WARN, f'{k} has not reached t = {self.t:.6f} s (or not received all that '
                                         f'was sent to it) within {waited:.2f} s: left out of the lockstep'))
        return all(k in self.dropped for k in behind)

    def gate_missing(self, subscribers) -> list[str]:
        """What the start gate still waits for (empty: the clock may start). subscribers: a
        callable giving the crank state topic's subscription count (asked only when needed)."""
        missing = []
        n = len(self.plant_time) - ('ecu' in self.plant_time)
        if n < self.n_plants:
            missing.append(f'{self.n_plants - n} of {self.n_plants} plant(s) on plant_status')
        if self.waiting_for_ecu() and 'ecu' not in self.plant_time:
            missing.append('the ECU on ecu_progress or ecu_reached')
        if self.gate_subscribers:
            subs = subscribers()
            if subs < self.gate_subscribers:
                missing.append(f'{self.gate_subscribers - subs} of {self.gate_subscribers} {self.topic} '
                               'subscription(s)')
        return missing

    # --- the timer
    def on_timer(self, now: float, subscribers=lambda: 0) -> TimerOut:
        """One call of the pacing timer at wall time now."""
        out = TimerOut(logs=self._logs)
        self._logs = []
        if now - self._last_timer > 0.5 * self.lockstep_timeout:
            self.tick_wall = now  # this process itself was paused: the plants' silence is no evidence
        self._last_timer = now
        if self.done():
            if not self._finished_reported and not self.stopped:
                self._finished_reported = True
                out.finished_now = True
            return out
        if self.k == 0:
            # the start gate (both modes): t = 0 held, and sent again, until every participant is there
            missing = self.gate_missing(subscribers)
            if missing:
                if now - self._last_repeat > REPEAT_AFTER:
                    out.repeat = True
                    self._last_repeat = now
                if now - self._gate_warned > GATE_WARN_AFTER:  # a participant that never comes is loud
                    self._gate_warned = now
                    out.logs.append((WARN, f'holding t = 0 for {now - self.gate_since:.0f} s at the start gate: '
                                           f'still waiting for {"; ".join(missing)}'))
                return out
        if not self.gate_open:
            self.gate_open = True
            self.tick_wall = now  # t = 0's wait for what was sent to the plants starts here, not at the hold's
            subs = f', {subscribers()} {self.topic} subscriptions' if self.gate_subscribers else ''
            out.logs.append((INFO, f'start gate open: {len(self.plant_time) - ("ecu" in self.plant_time)} '
                                   f'plant(s){subs}; clock running'))
        if self.mode == 'lockstep':
            for _ in range(LOCKSTEP_BURST):  # several ticks per timer call when the participants keep up
                if not self.caught_up(now) or self.done():
                    break
                out.ticks.append(self.step(now))
                self._last_repeat = now
            if not out.ticks and not self.done() and now - self._last_repeat > REPEAT_AFTER:
                out.repeat = True  # waiting: the same crank state again (a tick just published is not)
                self._last_repeat = now
            out.logs += self._logs
            self._logs = []
            return out
        if self.wall0 is None:
            self.wall0 = (now, self.t)
        due = self.wall0[1] + (now - self.wall0[0]) * self.rtf
        if (1.0 - EARLY) * self.tick <= due - self.t < self.tick:
            # a call a little before the next tick's due time: the timer came later at the origin
            # than now (its latency varies); the origin moves back to this call, and its tick goes
            # out, so that the ticks are due at the timer's calls with the least latency seen and a
            # call up to a tick late sends its tick on time
            self.wall0 = (self.wall0[0] - (self.t + self.tick - due) / self.rtf, self.wall0[1])
            behind = 1
        else:
            behind = int((due - self.t) / self.tick)
        if behind > 1:
            self.overruns += behind - 1
            if now - self._behind_logged >= BEHIND_LOG_PERIOD:
                self._behind_logged = now
                out.logs.append((WARN, f'falling behind real time: {self.overruns} overrun tick(s) so far '
                                       f'(t = {self.t:.3f} s)'))
        for _ in range(min(behind, CATCH_UP)):
            if self.done():
                break
            out.ticks.append(self.step(now))
        return out
