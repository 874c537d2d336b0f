"""plant_node: one valve. Integrates the physics core up to each /clock time.

Solenoid commands arrive on /<cylinder>/solenoid_command (e.g. /cyl1/solenoid_command)
with their execution time; each is applied exactly at that time inside the step
sequence. A command whose time has already passed is applied at once and counted as
a missed deadline; a command with a non-finite time or a sequence number that does
not increase is rejected and counted. Samples (every sample_decimation-th RK4 step)
are published in batches on /hvts/<valve_id>/state every publish_period of sim
time; one ValveEvent per actuation on /hvts/valve_events; progress on
/hvts/plant_status after every clock tick; health on /diagnostics.

Every valve parameter of ValveParams can be given as a ROS parameter (same name,
SI units); invalid values are rejected with the parameter, value and range.
"""
from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hvts_msgs.msg import CrankState, PlantStatus, SolenoidCommand, ValveEvent, ValveState
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ..engine import angle_at, parse_valve_id
from ..model.integrator import (C_ENERGY, C_LIFT, C_PA, C_PB, C_PS, C_SPOOL, C_T, C_VEL)
from ..model.params import ParameterError, ValveParams
from ..model.valve import IntegrationError, Valve, warm_up
from .common import CLOCK_QOS, RELIABLE, declare, result, s_to_stamp, stamp_to_s

OK, WARN, ERROR = 0, 1, 2  # diagnostic levels as ints (DiagnosticStatus uses bytes)
COMMAND_TO_U = {SolenoidCommand.OPEN: 1.0, SolenoidCommand.CLOSE: -1.0, SolenoidCommand.HOLD: 0.0}


class PlantNode(Node):
    def __init__(self, valve_id: str | None = None, **kwargs):
        super().__init__('plant_node', **kwargs)
        self.valve_id = declare(self, 'valve_id', valve_id or 'cyl1_intake1', 'valve simulated by this plant')
        parse_valve_id(self.valve_id)
        self.decimation = declare(self, 'sample_decimation', 10, 'publish every n-th RK4 step', 1, 100000)
        self.publish_period = declare(self, 'publish_period', 0.005, 'sim time between state batches',
                                      1e-4, 1.0, 's')
        values = {}
        for name, meta in ValveParams.spec().items():
            values[name] = declare(self, name, float(meta['default']), meta['description'],
                                   meta['lo'], meta['hi'], meta['unit'])
        self.params = ValveParams.from_mapping(values)  # raises ParameterError
        self.valve = Valve(self.params, decimation=self.decimation)
        warm_up(self.params)
        self.add_on_set_parameters_callback(self._on_set)
        cyl = self.valve_id.split('_')[0]
        self.create_subscription(Clock, '/clock', self._on_clock, CLOCK_QOS)
        self.create_subscription(CrankState, '/crank_state', self._on_crank, RELIABLE)
        self.create_subscription(SolenoidCommand, f'/{cyl}/solenoid_command', self._on_command, RELIABLE)
        self.state_pub = self.create_publisher(ValveState, f'/hvts/{self.valve_id}/state', RELIABLE)
        self.event_pub = self.create_publisher(ValveEvent, '/hvts/valve_events', RELIABLE)
        self.status_pub = self.create_publisher(PlantStatus, '/hvts/plant_status', RELIABLE)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.crank = (0.0, 0.0, 0.0)  # (t, angle, speed)
        self.pending: list[np.ndarray] = []
        self.next_publish = self.publish_period
        self.samples_published = 0
        self.batches = 0
        self.events_published = 0
        self.commands_applied = 0
        self.missed = 0
        self.rejected = 0
        self.last_seq = -1
        self.cmd_meta = {'open': (0.0, 0.0, 0, self.params.valve_stroke), 'close': (0.0, 0.0)}
        self.fault = ''
        self.level = OK
        self.create_timer(1.0, self._diagnostics)

    # parameters ---------------------------------------------------------------
    def _on_set(self, params):
        changes = {p.name: p.value for p in params if p.name in ValveParams.spec()}
        if changes:
            try:
                new = ValveParams.from_mapping(changes, base=self.params)
            except ParameterError as exc:
                return result(str(exc))
            try:
                self.valve.set_params(new)  # the state carries over
            except (ParameterError, ValueError) as exc:
                return result(str(exc))
            self.params = new
        return result(None)

    # inputs ---------------------------------------------------------------------
    def _on_crank(self, msg: CrankState):
        self.crank = (stamp_to_s(msg.header.stamp), msg.angle, msg.speed)

    def _angle(self, t):
        t0, a0, w = self.crank
        return angle_at(t, t0, a0, w)

    def _on_command(self, msg: SolenoidCommand):
        if msg.valve_id != self.valve_id:
            return
        t = msg.execution_time
        if not math.isfinite(t) or msg.command not in COMMAND_TO_U or msg.sequence <= self.last_seq:
            self.rejected += 1
            return
        self.last_seq = msg.sequence
        if t < self.valve.t:
            self.missed += 1
            t = self.valve.t
        self.valve.command(t, COMMAND_TO_U[msg.command])
        self.commands_applied += 1
        if msg.command == SolenoidCommand.OPEN:
            self.cmd_meta['open'] = (msg.execution_time, msg.target_angle, msg.cycle,
                                     msg.target_lift if msg.target_lift > 0 else self.params.valve_stroke)
        elif msg.command == SolenoidCommand.CLOSE:
            self.cmd_meta['close'] = (msg.execution_time, msg.target_angle)

    def _on_clock(self, msg: Clock):
        t = stamp_to_s(msg.clock)
        if self.fault:
            self._status(t)
            return
        try:
            adv = self.valve.advance_to(t)
        except IntegrationError as exc:
            self._safe_state(str(exc))
            self._status(t)
            return
        if len(adv.samples):
            self.pending.append(adv.samples)
        for e in adv.events:
            self._publish_event(e)
        if self.valve.t >= self.next_publish - 1e-12:
            self._publish_batch()
            while self.next_publish <= self.valve.t + 1e-12:
                self.next_publish += self.publish_period
        self._status(t)

    # outputs --------------------------------------------------------------------
    def _publish_batch(self):
        if not self.pending:
            return
        s = np.concatenate(self.pending)
        self.pending = []
        m = ValveState(valve_id=self.valve_id, first_sample=self.samples_published,
                       sample_period=self.params.dt * self.decimation)
        m.header.stamp = s_to_stamp(float(s[-1, C_T]))
        m.time = s[:, C_T].tolist()
        m.lift = s[:, C_LIFT].tolist()
        m.velocity = s[:, C_VEL].tolist()
        m.spool_position = s[:, C_SPOOL].tolist()
        m.p_a = s[:, C_PA].tolist()
        m.p_b = s[:, C_PB].tolist()
        m.p_supply = s[:, C_PS].tolist()
        m.supply_energy = s[:, C_ENERGY].tolist()
        self.state_pub.publish(m)
        self.samples_published += len(s)
        self.batches += 1

    def _publish_event(self, e):
        t_open_cmd, target_open, cycle, target_lift = self.cmd_meta['open']
        t_close_cmd, target_close = self.cmd_meta['close']
        m = ValveEvent(valve_id=self.valve_id, cycle=int(cycle), open_command_time=t_open_cmd,
                       close_command_time=t_close_cmd, opening_time=e['t_open'],
                       closing_time=e['t_close'], seating_time=e['t_seat'],
                       opening_angle=self._angle(e['t_open']) if math.isfinite(e['t_open']) else math.nan,
                       closing_angle=self._angle(e['t_close']) if math.isfinite(e['t_close']) else math.nan,
                       target_opening_angle=target_open, target_closing_angle=target_close,
                       timing_threshold=self.params.timing_lift_threshold, target_lift=target_lift,
                       peak_lift=e['peak_lift'],
                       peak_velocity=e['peak_velocity'], seating_velocity=e['seating_velocity'],
                       time_area=e['time_area'], supply_energy=e['supply_energy'])
        m.header.stamp = s_to_stamp(e['t_seat'])
        self.event_pub.publish(m)
        self.events_published += 1

    def _safe_state(self, cause: str):
        """Numerical guard tripped: stop integrating, report ERROR (the valve is commanded closed)."""
        self.fault = cause
        self.level = ERROR
        self.get_logger().error(f'{self.valve_id}: {cause}; plant stopped in safe state')
        self._diagnostics()

    def _status(self, t):
        m = PlantStatus(valve_id=self.valve_id, sim_time=max(self.valve.t, t if self.fault else self.valve.t),
                        samples_published=self.samples_published, batches_published=self.batches,
                        events_published=self.events_published, commands_applied=self.commands_applied,
                        missed_deadlines=self.missed, rejected_commands=self.rejected,
                        level=self.level, message=self.fault or 'ok')
        # lockstep: the plant has reached the clock when it sits on the last grid point before it
        if not self.fault and t - self.valve.t < self.params.dt:
            m.sim_time = t
        m.header.stamp = s_to_stamp(self.valve.t)
        self.status_pub.publish(m)

    def finish(self):
        """Flush the samples not yet published (call before shutdown)."""
        self._publish_batch()

    def _diagnostics(self):
        lvl = self.level if self.fault else (WARN if self.missed or self.rejected else OK)
        st = DiagnosticStatus(name=f'hvts/plant/{self.valve_id}', hardware_id=self.valve_id,
                              level=bytes([lvl]),
                              message=self.fault or ('missed deadlines' if self.missed else 'ok'))
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ('sim_time', f'{self.valve.t:.6f}'), ('missed_deadlines', self.missed),
            ('rejected_commands', self.rejected), ('samples_published', self.samples_published),
            ('events_published', self.events_published))]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = s_to_stamp(self.valve.t)
        self.diag_pub.publish(arr)


def main(args=None):
    from .common import run_node
    return run_node(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
