"""ecu_node: valve timing for every valve, sent ahead of time, corrected in closed loop.

Targets are crank angles of each cylinder's own cycle (0 = its intake TDC), for the
timing lift threshold crossing: intake_open_deg / intake_close_deg and
exhaust_open_deg / exhaust_close_deg; cylinders are offset by the firing order
1-3-4-2. For each valve the ECU keeps the hydraulic delay from command to threshold
crossing, d_open and d_close (initialised from an offline run of the physics core),
and sends a command with execution_time = t_target - d as soon as that time is less
than lead_time ahead. t_target is predicted from the current crank angle and speed.
Closed loop: every ValveEvent gives the measured delays; d <- d + gain (measured - d).
Because the delays are hydraulic (in seconds), not crank angles, they carry over
a speed change; the residual error after a step comes from speed prediction.
"""
from __future__ import annotations

import math

from hvts_msgs.msg import CrankState, SolenoidCommand, ValveEvent
from rclpy.node import Node

from ..engine import CYCLE, angle_error, cylinder_offset, parse_valve_id, valve_ids
from ..model.params import ValveParams
from .common import RELIABLE, check_range, declare, result, s_to_stamp, stamp_to_s

TIMING = ('intake_open_deg', 'intake_close_deg', 'exhaust_open_deg', 'exhaust_close_deg')


def nominal_delays(params: ValveParams | None = None) -> tuple[float, float]:
    """(OPEN command -> lift up through threshold, CLOSE command -> lift down through it) [s]."""
    from ..model.simulate import simulate
    run = simulate(params or ValveParams(), duration=0.015, open_at=1e-3, switching_time=4e-3)
    e = run.events[0]
    return e['t_open'] - 1e-3, e['t_close'] - 5e-3


class ValveSchedule:
    """Bookkeeping of one valve (no ROS): targets, delays, what has been sent."""

    def __init__(self, valve_id, n_cyl, open_deg, close_deg, d_open, d_close):
        self.valve_id = valve_id
        c, kind, _ = parse_valve_id(valve_id)
        self.cylinder = c
        off = cylinder_offset(c, n_cyl)
        self.target_open = (off + math.radians(open_deg)) % CYCLE
        self.target_close = (off + math.radians(close_deg)) % CYCLE
        self.d_open, self.d_close = d_open, d_close
        self.sent_open_for = -math.inf   # target time of the last OPEN sent
        self.sent_close_for = -math.inf
        self.seq = 0
        self.errors_deg: list[tuple[float, float]] = []


class EcuNode(Node):
    def __init__(self, **kwargs):
        super().__init__('ecu_node', **kwargs)
        self.n_cyl = declare(self, 'cylinders', 4, 'number of cylinders', 1, 16)
        self.vpc = declare(self, 'valves_per_cylinder', 4, 'valves per cylinder (2 or 4)', 2, 4)
        self.timing = {k: declare(self, k, v, f'target crank angle, {k}', 0.0, 720.0, 'deg')
                       for k, v in zip(TIMING, (10.0, 230.0, 490.0, 710.0))}
        self.closed_loop = declare(self, 'closed_loop', True, 'correct delays from valve events')
        self.gain = declare(self, 'loop_gain', 0.8, 'closed-loop gain on the delay error', 0.0, 1.0, '1')
        self.lead = declare(self, 'lead_time', 0.004, 'commands are sent this far ahead', 1e-4, 0.1, 's')
        for a, b in (('intake_open_deg', 'intake_close_deg'), ('exhaust_open_deg', 'exhaust_close_deg')):
            if self.timing[a] >= self.timing[b]:
                raise ValueError(f"parameter '{b}' = {self.timing[b]} is invalid: allowed "
                                 f"({self.timing[a]}, 720] deg (after {a})")
        d_open, d_close = nominal_delays()
        self.valves = {}
        for vid in valve_ids(self.n_cyl, self.vpc):
            kind = parse_valve_id(vid)[1]
            self.valves[vid] = ValveSchedule(vid, self.n_cyl, self.timing[f'{kind}_open_deg'],
                                             self.timing[f'{kind}_close_deg'], d_open, d_close)
        self.pubs = {c: self.create_publisher(SolenoidCommand, f'/cyl{c}/solenoid_command', RELIABLE)
                     for c in range(1, self.n_cyl + 1)}
        self.create_subscription(CrankState, '/crank_state', self._on_crank, RELIABLE)
        self.create_subscription(ValveEvent, '/hvts/valve_events', self._on_event, RELIABLE)
        self.add_on_set_parameters_callback(self._on_set)
        self.cycle = 0

    def _on_set(self, params):
        new = dict(self.timing)
        for p in params:
            if p.name in TIMING:
                reason = check_range(p.name, p.value, 0.0, 720.0, 'deg')
                if reason:
                    return result(reason)
                new[p.name] = float(p.value)
        for a, b in (('intake_open_deg', 'intake_close_deg'), ('exhaust_open_deg', 'exhaust_close_deg')):
            if new[a] >= new[b]:
                return result(f"parameter '{b}' = {new[b]} is invalid: allowed ({new[a]}, 720] deg")
        self.timing = new
        for v in self.valves.values():
            kind = parse_valve_id(v.valve_id)[1]
            off = cylinder_offset(v.cylinder, self.n_cyl)
            v.target_open = (off + math.radians(new[f'{kind}_open_deg'])) % CYCLE
            v.target_close = (off + math.radians(new[f'{kind}_close_deg'])) % CYCLE
        return result(None)

    def _time_to(self, target, angle, speed):
        return ((target - angle) % CYCLE) / speed

    def _on_crank(self, msg: CrankState):
        t = stamp_to_s(msg.header.stamp)
        w = msg.speed
        self.cycle = msg.cycle
        if w <= 1.0:
            return
        for v in self.valves.values():
            t_open = t + self._time_to(v.target_open, msg.angle, w)
            exec_open = t_open - v.d_open
            if exec_open >= t and exec_open - t <= self.lead and t_open > v.sent_open_for + 0.5 * CYCLE / w:
                self._send(v, SolenoidCommand.OPEN, exec_open, v.target_open, t)
                v.sent_open_for = t_open
            t_close = t + self._time_to(v.target_close, msg.angle, w)
            exec_close = t_close - v.d_close
            if (exec_close >= t and exec_close - t <= self.lead and v.sent_open_for < t_close
                    and t_close > v.sent_close_for + 0.5 * CYCLE / w
                    and exec_close > v.sent_open_for - v.d_open):
                self._send(v, SolenoidCommand.CLOSE, exec_close, v.target_close, t)
                v.sent_close_for = t_close

    def _send(self, v, command, exec_time, target, now):
        v.seq += 1
        m = SolenoidCommand(valve_id=v.valve_id, command=command, execution_time=exec_time,
                            sequence=v.seq, cycle=self.cycle, target_angle=target)
        m.header.stamp = s_to_stamp(now)
        self.pubs[v.cylinder].publish(m)

    def _on_event(self, e: ValveEvent):
        v = self.valves.get(e.valve_id)
        if v is None or not (math.isfinite(e.opening_time) and math.isfinite(e.closing_time)):
            return
        v.errors_deg.append((math.degrees(angle_error(e.opening_angle, e.target_opening_angle)),
                             math.degrees(angle_error(e.closing_angle, e.target_closing_angle))))
        if self.closed_loop:
            v.d_open += self.gain * ((e.opening_time - e.open_command_time) - v.d_open)
            v.d_close += self.gain * ((e.closing_time - e.close_command_time) - v.d_close)


def main(args=None):
    from .common import run_node
    return run_node(EcuNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
