"""Memory of the cores over a long run, without DDS: after the warm-up (every bounded window
full) the ECU, the plants and their shared bank keep no more per clock tick."""
import gc
import tracemalloc

import pytest

from hvts_ros.core_engine import CoreEngine
from hvts_ros.ecu import EcuCore
from hvts_ros.model.params import ValveParams
from hvts_ros.model.valve import BankPool
from hvts_ros.plant import PlantCore

pytestmark = pytest.mark.unit


class Forgetful(CoreEngine):
    """CoreEngine without its own record of every event and command (a node publishes them
    and keeps nothing)."""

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
        # 4 s: past every window (512 crank states = 2.56 s, 64 timing errors and events = 64 cycles,
        # 128 commands heard per valve = 64 cycles)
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
        per_batch = round(p.settings['publish_period'] / eng.tick)
        assert len(p.crank.states) <= 512 and all(len(kept) <= 64 for kept in p.commands_in_force.values()) and len(p.pending) <= per_batch


_MAPPED = """
import ctypes, sys
class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ('arena', 'ordblks', 'smblks', 'hblks', 'hblkhd', 'usmblks',
                                               'fsmblks', 'uordblks', 'fordblks', 'keepcost')]
try:
    info = ctypes.CDLL(None).mallinfo2
except (OSError, AttributeError):
    sys.exit(77)  # no glibc
info.restype = MallInfo2
from hvts_ros.nodes.recorder_node import pin_mmap_threshold
if sys.argv[1] == 'pin':
    assert pin_mmap_threshold()
for size in (4 << 20, 1 << 20, 1 << 20):
    before = info().hblkhd
    block = bytearray(size)
    print(size, info().hblkhd - before >= size, end=' ')
    del block
    print(info().hblkhd <= before)
"""


def _blocks_mapped(pin: bool) -> list[str]:
    """In a fresh process (a heap without free space of its own yet): for a 4 MiB block and
    then two of 1 MiB (a chunk's buffer), freed in turn, lines 'size mapped unmapped'."""
    import subprocess
    import sys
    r = subprocess.run([sys.executable, '-c', _MAPPED, 'pin' if pin else 'no'], capture_output=True, text=True)
    if r.returncode == 77:
        pytest.skip('no glibc')
    assert r.returncode == 0, r.stderr
    return r.stdout.split()


def test_the_recorder_maps_its_chunk_buffers_and_gives_them_back():
    """A chunk's buffers (1 MiB, its compressed copy) mapped for themselves and unmapped when
    freed, also after a larger block was freed: glibc's own threshold rises to that block's
    size, and the chunk buffers would come from the heap, where their space stays as free
    memory."""
    assert _blocks_mapped(pin=True) == ['4194304', 'True', 'True', '1048576', 'True', 'True',
                                        '1048576', 'True', 'True']
    assert _blocks_mapped(pin=False)[3:6] == ['1048576', 'False', 'True']  # (glibc's own threshold)
