"""The lockstep engine without DDS, for unit tests of the cores: a crank (tick, speed ramp,
trapezoidal angle as crank_node integrates it), one EcuCore and a PlantCore per valve,
wired as the graph wires them: per tick every plant integrates to the crank time, its
events reach the ECU, and the ECU's commands for the tick reach the plants before the
next tick."""
from __future__ import annotations

import math

from hvts_ros.ecu import EcuCore
from hvts_ros.engine import CYCLE, crank_speed_step, rpm_to_rad_s
from hvts_ros.plant import PlantCore


class CoreEngine:
    def __init__(self, ecu: EcuCore | None = None, rpm=3000.0, tick=0.005, plants=None, **ecu_kw):
        self.ecu = ecu or EcuCore(**dict(dict(cylinders=1, valves_per_cylinder=2), **ecu_kw))
        self.plants = plants or {v: PlantCore(v) for v in self.ecu.valves}
        self.tick = tick
        self.speed = self.setpoint = rpm_to_rad_s(rpm)
        self.ramp = 0.0           # [rad/s^2]
        self.k = 0
        self.angle = 0.0
        self.cycle = 0
        self.crank_signal = True
        self.wall = 0.0           # the nodes' wall clock [s]: one tick per tick
        self.events = []          # ValveEventData, all valves
        self.faults = []          # FaultChange
        self.commands = []        # EcuCommand
        self.verdicts = []        # (command, plant verdict)

    @property
    def t(self) -> float:
        return self.k * self.tick

    def set_speed(self, rpm, ramp_rpm_per_s=None):
        self.setpoint = rpm_to_rad_s(rpm)
        if ramp_rpm_per_s is not None:
            self.ramp = rpm_to_rad_s(ramp_rpm_per_s)

    @property
    def acceleration(self) -> float:
        """The crank's acceleration at this state [rad/s^2], as crank_node publishes it."""
        return crank_speed_step(self.speed, self.setpoint, self.ramp, self.tick) / self.tick

    def step(self):
        if self.k:
            w0 = self.speed
            self.speed = w0 + crank_speed_step(w0, self.setpoint, self.ramp, self.tick)
            self.angle += 0.5 * (w0 + self.speed) * self.tick
            if self.angle >= CYCLE:
                self.angle -= CYCLE
                self.cycle += 1
        t, a = self.t, self.acceleration
        for p in self.plants.values():
            out = p.on_crank(t, self.angle, self.speed, self.setpoint, acceleration=a, wall=self.wall)
            for e in out.events:
                self.events.append(e)
                self.faults += self.ecu.on_event(self.event_to_ecu(e))
        out = self.ecu.on_crank(t, self.angle, self.speed, self.setpoint, self.cycle, self.crank_signal,
                                now=self.wall, acceleration=a)
        self.deliver(out)
        self.k += 1
        self.wall += self.tick

    def event_to_ecu(self, e):
        """The event as the ECU receives it (a test may alter it in transit)."""
        return e

    def deliver(self, out):
        self.faults += out.faults
        for c in out.commands:
            self.commands.append(c)
            self.verdicts.append((c, self.plants[c.valve_id].on_command(c, c.stamp)))

    def run_cycles(self, n):
        target = self.cycle + n
        while self.cycle < target:
            self.step()

    def run_for(self, seconds):
        for _ in range(int(round(seconds / self.tick))):
            self.step()

    def events_of(self, vid, from_cycle=0):
        return [e for e in self.events if e.valve_id == vid and e.cycle >= from_cycle]


def deg_err(actual, target):
    from hvts_ros.engine import angle_error
    return math.degrees(angle_error(actual, target))
