"""crank_node: the one time source, the ROS adapter of hvts_ros.crank.CrankCore (time, ramp,
start gate, lockstep handshake, real-time pacing: see there). Publishes clock and crank_state, relative names in the
engine namespace (the root by default: /clock, /crank_state; `-r __ns:=/engine_a` moves
the engine: /engine_a/clock, /engine_a/crank_state, and every name below).

Modes (the rules are CrankCore's): lockstep, the clock advancing a tick once every plant
(lockstep_plants, a count) has reported on plant_status that it has integrated up to it and,
with lockstep_ecu, the ECU on ecu_progress (hvts_msgs/EcuProgress: every command delivered and
every event taken in) or on ecu_reached (rosgraph_msgs/Clock: an ECU of your own); a participant
silent for lockstep_timeout of wall time is left out, reported on /diagnostics (status
<engine>/hvts/crank_node, hvts/crank_node in the root), until it reports again; a waiting tick
goes out again every REPEAT_AFTER. realtime: paced by the wall clock at real_time_factor, a tick
that comes late counted as an overrun.

crank_signal = false injects a crank sensor loss: the crank states go on (they are the
simulated truth and the plants' time base) with crank_signal false, which the ECU
must treat as no signal.

Time: the crank is the time source, so it never runs on sim time itself: a
use_sim_time true that reaches it (e.g. a params file's `/**` section, as in
config/engine.yaml) is forced to false at start with one WARN line, and refused at
run time. A node in a namespaced engine that runs on sim time follows that engine's clock
with `-r /clock:=/engine_a/clock` (the harness gives its nodes that remap). Its timers
(ticks, lockstep timeout, diagnostics) run on the steady clock.

Falling behind (realtime): each tick that comes late is an overrun, logged at WARN
(at most once a second) and counted on /diagnostics: WARN while overruns occur,
ERROR when more than 10 % of the ticks of the last diagnostics period were late.
The diagnostics go out once a second and once more when stop_after_cycles is reached,
so that the last status holds the final count.

Engine speed follows engine_speed_rpm with a ramp of speed_ramp_rpm_per_s; both can be set at
run time.
"""
from __future__ import annotations

import time

from rclpy.clock import Clock as RosClock, ClockType
from rclpy.parameter import Parameter
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hvts_msgs.msg import CrankState, EcuProgress, PlantStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ..crank import GATE_WARN_AFTER, INFO, REPEAT_AFTER, CrankCore  # noqa: F401 (REPEAT_AFTER: for its readers)
from ..engine import rad_s_to_rpm
from ..schema import (CLOCK_TOPIC, CRANK_STATE_TOPIC, DIAGNOSTICS_TOPIC, ECU_PROGRESS_TOPIC, ECU_REACHED_TOPIC,
                      PLANT_STATUS_TOPIC, diagnostic_name)
from ..cdr import RawWriter
from ..wire import s_to_sec_nanosec, status_entries
from ..parameters import CRANK
from .common import CLOCK_QOS, RELIABLE, declare_all, on_set_check, result, s_to_stamp, stamp_to_s, unless_destroyed

CRANK_RT_PRIORITY = 10  # SCHED_FIFO priority of the crank's threads in real time (1..99)
FIFO_MIN_PERIOD = 1e-3  # [s] of wall time: the shortest pacing-timer period that runs in SCHED_FIFO
FIFO_MAX_CORES = 0.5    # [1] cores: a crank in SCHED_FIFO that uses more leaves it (it takes under 0.1)


def _core_view(name: str) -> property:
    """A read-only view of the node's CrankCore attribute `name`."""
    return property(lambda self: getattr(self.core, name))


class CrankNode(Node):
    def __init__(self, own_process: bool = False, **kwargs):
        """own_process: the crank is alone in its process (crank_node's main), whose threads it
        may then raise in priority in real time (_raise_priority); never a process it shares."""
        super().__init__('crank_node', **kwargs)
        self.own_process = own_process
        self._destroyed = False
        self._fifo = False  # the crank's threads in SCHED_FIFO (_raise_priority)
        self._busy_last = (time.monotonic(), time.process_time())
        if self.get_parameter('use_sim_time').value:
            self.set_parameters([Parameter('use_sim_time', value=False)])
            self.get_logger().warning('use_sim_time forced to false: crank_node is the time source '
                                      f'(it publishes {self.resolve_topic_name(CLOCK_TOPIC)}) and cannot wait on its own '
                                      'clock')
        v = declare_all(self, CRANK)
        p = dict(rpm=v['engine_speed_rpm'], ramp=v['speed_ramp_rpm_per_s'], mode=v['mode'], rtf=v['real_time_factor'],
                 tick=v['tick_period'], n_plants=v['lockstep_plants'], lockstep_ecu=v['lockstep_ecu'],
                 lockstep_timeout=v['lockstep_timeout'], gate_subscribers=v['start_gate_subscribers'],
                 stop_after_cycles=v['stop_after_cycles'], crank_signal=v['crank_signal'])
        self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        self.state_pub = self.create_publisher(CrankState, CRANK_STATE_TOPIC, RELIABLE)
        self._write_clock, self._write_state = RawWriter(Clock), RawWriter(CrankState)
        self.crank_topic = self.state_pub.topic_name  # resolved: <engine namespace>/crank_state
        self.core = CrankCore(**p, now=time.monotonic(), topic=self.crank_topic)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        # (what the executor had queued before destroy_node comes to nothing: unless_destroyed)
        self.create_subscription(PlantStatus, PLANT_STATUS_TOPIC, unless_destroyed(self, self._on_status), RELIABLE)
        if self.mode == 'lockstep':  # the ECU's handshake (in real time nothing waits for it)
            self.create_subscription(Clock, ECU_REACHED_TOPIC, unless_destroyed(self, self._on_ecu), CLOCK_QOS)
            self.create_subscription(EcuProgress, ECU_PROGRESS_TOPIC, unless_destroyed(self, self._on_progress),
                                     CLOCK_QOS)
        self.run_start = None  # (wall [s, CLOCK_MONOTONIC], sim time [s]) of the first tick's publication
        self.published_wall = time.monotonic()  # wall time the newest tick was published at
        self._diag_last = (0, 0)  # (k, overruns) at the last diagnostics
        self.finished = False
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.timer = self.create_timer(self.core.timer_period(), unless_destroyed(self, self._on_timer), clock=steady)
        self.diag_timer = self.create_timer(1.0, unless_destroyed(self, self._diagnostics), clock=steady)
        if self.mode == 'realtime' and own_process:
            self._raise_priority()
        self._publish(self.core.state())
        c = self.core
        waits = ([f'{c.n_plants} plant(s) report on {self.resolve_topic_name(PLANT_STATUS_TOPIC)}']
                 if c.n_plants else [])
        if c.waiting_for_ecu():
            waits.append(f'the ECU reports on {self.resolve_topic_name(ECU_REACHED_TOPIC)}')
        if c.gate_subscribers:
            waits.append(f'{self.crank_topic} has {c.gate_subscribers} subscriptions')
        self.get_logger().info(
            f'ready: {c.mode}, {c.rpm:.0f} rpm, tick {c.tick * 1e3:g} ms'
            + (f', real-time factor {c.rtf:g}' if c.mode == 'realtime' else '')
            + (f', stop after {c.stop_after_cycles} cycles' if c.stop_after_cycles else '')
            + ('; holding t = 0 until ' + ' and '.join(waits) if waits else '; clock running'))

    # what harnesses and tests read: the core's state and settings (read-only here; set them
    # through the parameters)
    mode, tick, k, t, cycle, angle, speed, overruns, dropped = map(
        _core_view, ('mode', 'tick', 'k', 't', 'cycle', 'angle', 'speed', 'overruns', 'dropped'))
    rpm, ramp, rtf, n_plants, lockstep_ecu, lockstep_timeout, gate_subscribers, stop_after_cycles, crank_signal = map(
        _core_view, ('rpm', 'ramp', 'rtf', 'n_plants', 'lockstep_ecu', 'lockstep_timeout', 'gate_subscribers',
                     'stop_after_cycles', 'crank_signal'))

    def _on_set(self, params):
        """Validation only (the changes are applied in _post_set, once every callback accepted)."""
        reason = on_set_check(CRANK, params)
        if reason:
            return result(reason)
        for p in params:
            if p.name == 'use_sim_time' and p.value:
                return result("parameter 'use_sim_time' = True is invalid: allowed false (crank_node is "
                              'the time source: it publishes the clock)')
        return result(None)

    def _post_set(self, params):
        c = self.core
        for p in params:
            if p.name == 'engine_speed_rpm':
                c.rpm = float(p.value)
            elif p.name == 'speed_ramp_rpm_per_s':
                c.ramp = float(p.value)
            elif p.name == 'real_time_factor':
                c.set_rtf(p.value)
                if c.mode == 'realtime':
                    self.timer.timer_period_ns = int(c.timer_period() * 1e9)
                    if self.own_process:
                        self._raise_priority()
            elif p.name == 'lockstep_timeout':
                c.lockstep_timeout = float(p.value)
            elif p.name == 'crank_signal':
                c.crank_signal = bool(p.value)
            elif p.name == 'lockstep_plants':
                c.n_plants = int(p.value)
            elif p.name == 'lockstep_ecu':
                c.lockstep_ecu = bool(p.value)
            elif p.name == 'start_gate_subscribers':
                c.gate_subscribers = int(p.value)
            elif p.name == 'stop_after_cycles':
                c.set_stop_after_cycles(p.value)

    def _on_status(self, msg: PlantStatus):
        now = time.monotonic()
        for e in status_entries(msg):  # (one entry per plant of the reporting process)
            self.core.on_status(e.valve_id, e.sim_time, e.ecu_epoch, e.last_sequence, e.events_published,
                                e.commands_received, now)
        self._reported()

    def _on_ecu(self, msg: Clock):
        self.core.on_ecu_reached(stamp_to_s(msg.clock), time.monotonic())
        self._reported()

    def _on_progress(self, msg):
        self.core.on_progress(msg.ecu_epoch, msg.valve_ids, msg.commands_sent, msg.events_received,
                              stamp_to_s(msg.header.stamp), time.monotonic(), msg.commands_before_run)
        self._reported()

    def _reported(self):
        """Lockstep: the next tick goes out as soon as the last report it waits for is in (the
        timer only polls, CrankCore.timer_period)."""
        if self.core.mode == 'lockstep':
            self._on_timer()

    def destroy_node(self):
        self._destroyed = True
        return super().destroy_node()

    def _on_timer(self):
        out = self.core.on_timer(time.monotonic(), lambda: self.count_subscribers(self.crank_topic))
        for level, text in out.logs:  # (one call site per severity: rclpy refuses a site that changes it)
            if level == INFO:
                self.get_logger().info(text)
            else:
                self.get_logger().warning(text)
        for tick in out.ticks:
            self._publish(tick)
        if out.repeat:
            self._send()
        if out.finished_now:
            self._diagnostics()
            self.get_logger().info(f'stopped after {self.core.cycle} cycles at t = {self.core.t:.6f} s, '
                                   f'{self.core.overruns} overrun(s)')

    def _publish(self, s):
        """A new tick's crank state (and clock)."""
        self.published_wall = time.monotonic()
        if self.run_start is None and s.t > 0:
            self.run_start = (self.published_wall, s.t)
        stamp = s_to_sec_nanosec(s.t)
        # as CDR bytes (cdr.RawWriter, a raw publish: rclpy's message objects and their conversion
        # cost more); the fields of CrankState after its header in its field order
        self._sent = (self._write_clock(stamp),
                      self._write_state((*stamp, ''), s.angle, s.speed, s.speed_setpoint, s.acceleration, s.cycle,
                                        s.cycle_start, s.crank_signal))
        self._send()

    def _send(self):
        """The current tick's clock and crank state, first or again: the same messages (a
        set point or crank_signal changed since goes out with the next tick)."""
        self.clock_pub.publish(self._sent[0])
        self.state_pub.publish(self._sent[1])

    def stop(self):
        """Hold the clock where it is (a harness calls this before draining the graph)."""
        self.core.stopped = True
        self.finish()

    def finish(self, timeout=None):
        """Log the stop and publish the final diagnostics (run_node calls this on SIGINT/SIGTERM)."""
        if self.finished:
            return
        self.finished = True
        self.core.stopped = True
        if self.context.ok():
            self._diagnostics()
            self.get_logger().info(f'stopping: clock held at t = {self.core.t:.6f} s, cycle {self.core.cycle}, '
                                   f'{self.core.overruns} overrun(s)')

    def _raise_priority(self):
        """The crank paces real time for the whole graph: a tick delayed by the scheduler is an
        overrun for everyone. So in real time the crank's threads (every one: Linux keeps the
        scheduling class per thread, and the DDS threads started before this call would keep
        theirs; later ones inherit it) run in SCHED_FIFO at CRANK_RT_PRIORITY: the crank takes
        a small part of a core and is then woken at once, whatever the plants and the ECU do.
        Measured in 60 s recorded real-time runs at 3000 rpm (2026-12-18): the 99.9th
        percentile of its pacing timer's lateness 0.1-0.2 ms, against 2.6-2.8 ms at nice -10,
        where 1 to 18 ticks per run came late. A crank in SCHED_FIFO that kept a core busy
        would take it from every other process of the machine (the kernel's real-time
        throttling leaves others 5 % of it, by default), so it runs at nice -10 instead:
        - while its pacing timer fires more often than every FIFO_MIN_PERIOD (a small
          tick_period, a large real_time_factor: the crank is then busy nearly all the time);
        - once it has used more than FIFO_MAX_CORES of a core over a diagnostics period
          (_check_busy: a large engine, a long catch-up), until real_time_factor is set again;
        - without the right to SCHED_FIFO (CAP_SYS_NICE or RLIMIT_RTPRIO), as it says.
        Nice -10 ranks it against the node processes of its session (the kernel's autogroups
        weigh sessions against each other, and the harness starts its node processes in its
        own); without the right to that either, it runs as it is and says so. Called at start
        and whenever real_time_factor changes."""
        from ..procs import ordinary_threads, realtime_threads
        if self.core.timer_period() >= FIFO_MIN_PERIOD:
            try:
                realtime_threads(CRANK_RT_PRIORITY)
                self._fifo = True
                return
            except OSError as exc:
                ordinary_threads()  # none left in SCHED_FIFO by a refusal part way
                self._nice(f'SCHED_FIFO refused: {exc.strerror}')
                return
        ordinary_threads()
        self._nice(f'pacing timer every {self.core.timer_period() * 1e3:.3g} ms, under '
                   f'{FIFO_MIN_PERIOD * 1e3:g} ms: not in SCHED_FIFO')

    def _nice(self, why: str):
        """The crank's threads at nice -10 (SCHED_OTHER); why, logged."""
        from ..procs import renice_threads
        self._fifo = False
        try:
            renice_threads(-10)
            self.get_logger().info(f'realtime pacing at nice -10 ({why})')
        except OSError as exc:
            self.get_logger().info(f'realtime pacing at normal priority ({why}; nice -10 refused: {exc.strerror})')

    def _check_busy(self):
        """Once a diagnostics period: a crank in SCHED_FIFO that used more than FIFO_MAX_CORES
        of a core since the last check goes to nice -10 (see _raise_priority)."""
        now, cpu = time.monotonic(), time.process_time()
        (w0, c0), self._busy_last = self._busy_last, (now, cpu)
        if self._fifo and now > w0 and (cpu - c0) / (now - w0) > FIFO_MAX_CORES:
            from ..procs import ordinary_threads
            ordinary_threads()
            self.get_logger().warning(f'the crank used {(cpu - c0) / (now - w0):.2f} of a core in SCHED_FIFO '
                                      f'(more than {FIFO_MAX_CORES}): it leaves SCHED_FIFO')
            self._nice(f'used more than {FIFO_MAX_CORES} of a core')

    def run_pace(self) -> tuple[float, float]:
        """(sim, wall) [s] from the first tick's publication to the newest one's, both over the
        same interval (the timer's lateness at both ends alike): their ratio is the real-time
        factor the crank kept (the bench reports it). (0, 0) before the second tick."""
        if self.run_start is None:
            return 0.0, 0.0
        return self.core.t - self.run_start[1], max(0.0, self.published_wall - self.run_start[0])

    def _diagnostics(self):
        self._check_busy()
        c = self.core
        k0, o0 = self._diag_last
        self._diag_last = (c.k, c.overruns)
        late = c.overruns - o0
        level = (DiagnosticStatus.OK if late == 0 else
                 DiagnosticStatus.ERROR if late > 0.1 * max(c.k - k0, 1) else DiagnosticStatus.WARN)
        ns = self.get_namespace()
        st = DiagnosticStatus(name=diagnostic_name(ns, 'hvts/crank_node'), hardware_id=diagnostic_name(ns, 'crank'),
                              level=level,
                              message=f'{c.mode}, {rad_s_to_rpm(c.speed):.0f} rpm'
                              + (f'; {late} overrun tick(s) of {c.k - k0} since the last status' if late else ''))
        st.values = [KeyValue(key='sim_time', value=f'{c.t:.6f}'),
                     KeyValue(key='wall_time', value=f'{time.monotonic():.6f}'),  # CLOCK_MONOTONIC [s]
                     KeyValue(key='overruns', value=str(c.overruns)),
                     # sim and wall time from the first tick's publication to the newest one's
                     KeyValue(key='run_sim_time', value=f'{self.run_pace()[0]:.6f}'),
                     KeyValue(key='run_wall_time', value=f'{self.run_pace()[1]:.6f}'),
                     KeyValue(key='overruns_last_period', value=str(late)),
                     KeyValue(key='stopped', value=str(bool(c.done())).lower()),
                     KeyValue(key='cycle', value=str(c.cycle)),
                     KeyValue(key='plants_left_out_of_lockstep', value=','.join(sorted(c.dropped)))]
        if c.k == 0 and time.monotonic() - c.gate_since > GATE_WARN_AFTER:
            missing = c.gate_missing(lambda: self.count_subscribers(self.crank_topic))
            if missing:
                st.level = max(st.level, DiagnosticStatus.WARN)
                st.message += f'; holding t = 0 at the start gate, waiting for {"; ".join(missing)}'
        if c.dropped:
            st.level = max(st.level, DiagnosticStatus.WARN)
            st.message += f'; left out of the lockstep: {", ".join(sorted(c.dropped))}'
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = s_to_stamp(c.t)
        self.diag_pub.publish(arr)


def crank_node():
    """The crank node of a process of its own."""
    return CrankNode(own_process=True)


def main(args=None):
    from .common import run_node
    return run_node(crank_node, args)


if __name__ == '__main__':
    raise SystemExit(main())
