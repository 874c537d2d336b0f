"""The lockstep engine without DDS, for unit tests of the cores: the crank's core (CrankCore:
tick, speed ramp, trapezoidal angle), one EcuCore and a PlantCore per valve, wired as the
graph wires them: per tick the ECU takes the events due by its hand-over rule and acts on the
crank state, every plant integrates to it, its events are held by the ECU, and the ECU's
commands for the tick reach the plants before the next tick."""
from __future__ import annotations

import math

from hvts_ros.ecu import EcuCore
from hvts_ros.crank import CrankCore
from hvts_ros.engine import rpm_to_rad_s
from hvts_ros.model.integrator import CR_P, CR_T
from hvts_ros.model.params import ValveParams
from hvts_ros.plant import PlantCore
from hvts_ros.rail import RailCore


class CoreEngine:
    def __init__(self, ecu: EcuCore | None = None, rpm=3000.0, tick=0.005, plants=None, **ecu_kw):
        self.ecu = ecu or EcuCore(**dict(dict(cylinders=1, valves_per_cylinder=2), **ecu_kw))
        self.plants = plants or {v: PlantCore(v) for v in self.ecu.valves}
        # the crank of crank_node (speed held until set_speed gives a ramp)
        self.crank = CrankCore(rpm=rpm, ramp=0.0, tick=tick, mode='lockstep', lockstep_ecu=False)
        self._k = 0               # ticks processed: the next is at k * tick
        self.crank_signal = True
        self.wall = 0.0           # the ECU's wall clock [s]: one tick per tick
        self.previous = None      # sim time of the crank state the ECU acted on last [s]
        self.events = []          # ValveEventData, all valves
        self.faults = []          # FaultChange
        self.commands = []        # EcuCommand
        self.verdicts = []        # (command, plant verdict)

    tick = property(lambda self: self.crank.tick)
    speed = property(lambda self: self.crank.speed, lambda self, v: setattr(self.crank, 'speed', v))
    angle = property(lambda self: self.crank.angle, lambda self, v: setattr(self.crank, 'angle', v))
    cycle = property(lambda self: self.crank.cycle, lambda self, v: setattr(self.crank, 'cycle', v))
    setpoint = property(lambda self: rpm_to_rad_s(self.crank.rpm))

    @property
    def k(self) -> int:
        return self._k

    @k.setter
    def k(self, v: int):  # (a test restarts the crank at 0)
        self._k = v
        self.crank.k = max(v - 1, 0)

    @property
    def t(self) -> float:
        return self.k * self.tick

    def set_speed(self, rpm, ramp_rpm_per_s=None):
        self.crank.rpm = float(rpm)
        if ramp_rpm_per_s is not None:
            self.crank.ramp = float(ramp_rpm_per_s)

    @property
    def acceleration(self) -> float:
        """The crank's acceleration at this state [rad/s^2], as crank_node publishes it."""
        return self.crank.state().acceleration

    def step(self):
        """One tick as the lockstep graph runs it: every plant integrates to the crank state and
        its events are held by the ECU (as ecu_node holds what arrives); the ECU takes the events
        due by its rule (EcuCore.take_events_due: those of this tick's integration are not) and
        acts on the crank state; its commands reach the plants before the next tick."""
        if self._k:
            self.crank.step(self.wall)
        t, a = self.t, self.acceleration
        for p in self.plants.values():
            out = p.on_crank(t, self.angle, self.speed, self.setpoint, acceleration=a, wall=self.wall)
            for e in out.events:
                self.events.append(e)
                self.ecu.hold_event(self.event_to_ecu(e))
        self.faults += self.ecu.take_events_due(t, self.previous)
        out = self.ecu.on_crank(t, self.angle, self.speed, self.setpoint, self.cycle, self.crank_signal,
                                now=self.wall, acceleration=a)
        self.previous = t
        self.deliver(out)
        self._k += 1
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


class RailEngine(CoreEngine):
    """The core loop with every plant on one RailBank (as a plant_container of the whole engine
    hosts them) and the rail's samples reaching the ECU after each tick (the RailState batches)."""

    def __init__(self, ecu, **kw):
        self.rail = RailCore(valve_ids=list(ecu.valves))
        bank = self.rail.bank_for(ValveParams().dt)
        super().__init__(ecu, plants={v: PlantCore(v, bank=bank) for v in ecu.valves}, **kw)

    def step(self):
        super().step()
        b = self.rail.take_batch()
        if b is not None:
            self.ecu.on_rail(b.rail_id, b.valve_ids, b.samples[:, CR_T], b.samples[:, CR_P])
