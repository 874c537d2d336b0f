"""plant_bank_node: many valve plants in one process, integrated on all cores.

The same plant as plant_node (ValvePlant: commands at their exact times, batched
state on /hvts/<valve_id>/state, one ValveEvent per actuation, a PlantStatus per
valve and tick, /diagnostics per valve, guard and restart behaviour), for the
valves listed in `valve_ids` (default: the 16 valves of the 4-cylinder engine).
What differs is the plumbing: one /clock and one /crank_state subscription for
all valves instead of one each, and on every tick the valves are integrated in
`threads` threads at once (the compiled RK4 releases the GIL), so the 2 cores of
this machine both work on the integration. The crank's lockstep and the ECU see
exactly the same topics as with one plant_node per valve.

All valves of a bank share the valve parameters (a set_parameters call changes
them for every valve); fault injection (`fault`) applies to every valve of the
bank, so inject faults with a separate plant_node instead.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

from hvts_msgs.msg import CrankState, SolenoidCommand
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ..engine import parse_valve_id, valve_ids
from ..model.params import ParameterError
from ..model.valve import warm_up
from .common import CLOCK_QOS, RELIABLE, declare, result, stamp_to_s
from .plant_node import (ValvePlant, declare_plant_settings, declare_valve_params, plant_publishers,
                         shared_publishers)


class PlantBankNode(Node):
    def __init__(self, **kwargs):
        super().__init__('plant_bank_node', **kwargs)
        self.declare_parameter('valve_ids', valve_ids(4, 4))
        ids = list(self.get_parameter('valve_ids').value)
        if not ids or len(set(ids)) != len(ids):
            raise ParameterError('valve_ids', ids, 'a non-empty list of distinct valve ids')
        for vid in ids:
            parse_valve_id(vid)
        self.threads = declare(self, 'threads', 2, 'integration threads (the compiled RK4 releases the GIL)',
                               1, 64)
        settings = declare_plant_settings(self)
        params = declare_valve_params(self)
        warm_up(params)
        cylinders = sorted({parse_valve_id(v)[0] for v in ids})
        self.cmd_subs = {c: self.create_subscription(SolenoidCommand, f'/cyl{c}/solenoid_command',
                                                     lambda m, c=c: self._on_command(c, m), RELIABLE)
                         for c in cylinders}
        shared = shared_publishers(self)
        self.plants = [ValvePlant(self, vid, params, settings,
                                  plant_publishers(self, vid, self.cmd_subs[parse_valve_id(vid)[0]], shared))
                       for vid in ids]
        self.by_cylinder = {c: [p for p in self.plants if p.cylinder == c] for c in cylinders}
        n = max(1, min(self.threads, len(self.plants)))
        self.chunks = [self.plants[i::n] for i in range(n)]
        self.pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix='hvts-rk4')
        self.add_on_set_parameters_callback(self._on_set)
        self.create_subscription(Clock, '/clock', self._on_clock, CLOCK_QOS)
        self.create_subscription(CrankState, '/crank_state', self._on_crank, RELIABLE)
        self.create_timer(1.0, self._diagnostics)

    def _on_command(self, cylinder, msg):
        for p in self.by_cylinder[cylinder]:
            p.on_command(msg)

    def _on_crank(self, msg):
        for p in self.plants:
            p.on_crank(msg)

    def _on_clock(self, msg: Clock):
        t = stamp_to_s(msg.clock)
        ready = [[p for p in chunk if p.begin_tick(t)] for chunk in self.chunks]
        list(self.pool.map(lambda chunk: [p.advance(t) for p in chunk], ready))
        for chunk in ready:
            for p in chunk:
                p.end_tick(t)

    def _on_set(self, params):
        try:
            checked = [p.check_set(params) for p in self.plants]
        except (ParameterError, ValueError) as exc:
            return result(str(exc))
        for p in params:
            if p.name in ('valve_ids', 'threads'):
                return result(f"parameter '{p.name}' cannot change at run time: allowed at start only")
        for plant, (new, fault) in zip(self.plants, checked):
            plant.apply_set(params, new, fault)
        return result(None)

    def _diagnostics(self):
        for p in self.plants:
            p.diagnostics()

    def finish(self):
        """Flush the samples not yet published (call before shutdown)."""
        for p in self.plants:
            p.finish()

    def destroy_node(self):
        self.pool.shutdown(wait=True)
        return super().destroy_node()


def main(args=None):
    from .common import run_node
    return run_node(PlantBankNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
