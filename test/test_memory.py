"""Memory of the cores over a long run, without DDS: after the warm-up (every bounded window
full) the ECU, the plants and their shared bank keep no more per clock tick."""
import gc
import tracemalloc

import pytest

from core_loop import CoreEngine
from hvts_ros.ecu import EcuCore
from hvts_ros.model.params import ValveParams
from hvts_ros.model.valve import BankPool
from hvts_ros.plant import PlantCore

pytestmark = pytest.mark.unit


class Forgetful(CoreEngine):
    """The lockstep of core_loop without its own record of every event and command (a node
    publishes them and keeps nothing)."""

    def step(self):
        super().step()
        self.events.clear()
        self.commands.clear()
        self.verdicts.clear()
        self.faults.clear()


def test_the_cores_keep_no_more_per_tick_after_the_warm_up():
    ecu = EcuCore(cylinders=1, valves_per_cylinder=4)
    pool = BankPool()  # as plant_container integrates its plants
    plants = {v: PlantCore(v, ValveParams(), 100, bank=pool) for v in ecu.valves}
    eng = Forgetful(ecu=ecu, plants=plants)
    eng.run_for(0.5)
    tracemalloc.start()  # (it counts what is allocated from here on: the windows must turn over)
    try:
        # 4 s: past every window (512 crank states = 2.56 s, 64 timing errors and events = 64 cycles)
        eng.run_for(4.0)
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        eng.run_for(4.0)  # 800 ticks, 100 cycles, 400 actuations
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert sum(p.events_published for p in plants.values()) > 500  # the valves actuated throughout
    # a leak of one small object per tick and valve (56 B x 800 x 4 = 180 kB) is far above this;
    # below it: the windows' ints as the sequences and cycles pass 256 (Python's small ints), 16 kB at most
    assert grown < 32_000, f'{grown} bytes kept over 4 s of engine time after the warm-up'
    for p in plants.values():
        # the last 512 crank states, the last 64 commands in force, the ticks of one publish period
        assert len(p.crank.states) <= 512 and len(p.commands_in_force) <= 64 and len(p.pending) <= 4
