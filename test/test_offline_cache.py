"""The offline tables kept on disk (hvts_ros.model.offline_cache): a result read back is the one
computed, bit for bit; each argument value and each version of the code has its own entry; a
damaged entry or a folder that cannot be written costs a computation, never a wrong value."""
import os
import pickle
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hvts_ros.model import CACHE_BASE, offline_cache
from hvts_ros.model.offline_cache import offline_table, table_key
from hvts_ros.model.params import ValveParams


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty table folder of this test's own."""
    monkeypatch.setattr(offline_cache, 'cache_folder', lambda: tmp_path / 'tables')
    return tmp_path / 'tables'


def _counted():
    calls = []

    @offline_table
    def table(params, steps=3):
        calls.append((params, steps))
        return (params.supply_pressure * np.linspace(0.0, 1.0, steps), float(np.sqrt(params.piston_diameter)))
    return table, calls


def test_a_table_read_back_is_the_one_computed_bit_for_bit_and_computed_once(cache):
    table, calls = _counted()
    p = ValveParams()
    first = table(p)
    again = table(p)
    assert len(calls) == 1
    assert again[0].tobytes() == first[0].tobytes() and again[1] == first[1]
    assert len(list(cache.rglob('*.pkl'))) == 1


def test_every_argument_value_has_its_own_entry(cache):
    table, calls = _counted()
    p = ValveParams()
    nudged = replace(p, supply_pressure=np.nextafter(p.supply_pressure, np.inf))  # one ulp
    for args, kw in (((p,), {}), ((nudged,), {}), ((p,), {'steps': 4}), ((p, 4), {})):
        table(*args, **kw)
    # (p, steps=4) and (p, 4) are two spellings: two entries, each right
    assert len(calls) == 4 and len(list(cache.rglob('*.pkl'))) == 4
    assert table(nudged)[0][-1] == nudged.supply_pressure != p.supply_pressure
    assert len(calls) == 4


def test_keys_are_exact_and_order_free():
    @offline_table
    def f(*a, **k):
        return None
    assert table_key(f, ({'a': 1.0, 'b': [1, 2]},), {}) == table_key(f, ({'b': [1, 2], 'a': 1.0},), {})
    assert table_key(f, (0.1,), {}) != table_key(f, (np.nextafter(0.1, 1.0),), {})
    assert table_key(f, (0.0,), {}) != table_key(f, (-0.0,), {})
    assert table_key(f, (1,), {}) != table_key(f, (1.0,), {})
    with pytest.raises(TypeError, match='no exact key'):
        table_key(f, (object(),), {})


def test_a_damaged_entry_is_computed_again_and_rewritten(cache):
    table, calls = _counted()
    p = ValveParams()
    good = table(p)
    (entry,) = cache.rglob('*.pkl')
    entry.write_bytes(b'not a pickle')
    assert table(p)[1] == good[1] and len(calls) == 2
    assert pickle.loads(entry.read_bytes()[32:])[1] == good[1]


def test_a_flipped_bit_is_found_and_the_table_computed_again(cache):
    table, calls = _counted()
    p = ValveParams()
    good = table(p)
    (entry,) = cache.rglob('*.pkl')
    data = bytearray(entry.read_bytes())
    data[-12] ^= 1  # inside the pickled floats: still a well-formed pickle
    entry.write_bytes(bytes(data))
    again = table(p)
    assert len(calls) == 2 and again[0].tobytes() == good[0].tobytes() and again[1] == good[1]
    assert entry.read_bytes()[32:] == pickle.dumps(good, protocol=pickle.HIGHEST_PROTOCOL)


def test_table_files_take_their_mode_from_the_umask(cache):
    old = os.umask(0o022)
    try:
        _counted()[0](ValveParams())
    finally:
        os.umask(old)
    (entry,) = cache.rglob('*.pkl')
    assert entry.stat().st_mode & 0o777 == 0o644
    assert not list(cache.rglob('*.tmp'))


def test_an_unwritable_folder_computes_each_time(tmp_path, monkeypatch):
    blocker = tmp_path / 'file'
    blocker.write_text('a file where the folder would go')
    monkeypatch.setattr(offline_cache, 'cache_folder', lambda: blocker / 'tables')
    table, calls = _counted()
    p = ValveParams()
    assert table(p)[1] == table(p)[1] and len(calls) == 2


def test_an_exception_is_not_kept(cache):
    calls = []

    @offline_table
    def failing(x):
        calls.append(x)
        raise ValueError(x)
    for _ in range(2):
        with pytest.raises(ValueError):
            failing(1.0)
    assert len(calls) == 2 and not list(cache.rglob('*.pkl'))


def test_the_folder_follows_the_code_and_can_be_turned_off(monkeypatch, tmp_path):
    offline_cache.cache_folder.cache_clear()
    try:
        folder = offline_cache.cache_folder()
        assert folder.parent == Path(CACHE_BASE)
        # a copy of the package with one source file changed has another folder
        pkg = tmp_path / 'hvts_ros'
        shutil.copytree(offline_cache._PACKAGE, pkg, ignore=shutil.ignore_patterns('__pycache__'))
        (pkg / 'sweep.py').write_text((pkg / 'sweep.py').read_text() + '\n# edited\n')
        monkeypatch.setattr(offline_cache, '_PACKAGE', pkg)
        offline_cache.cache_folder.cache_clear()
        assert offline_cache.cache_folder() != folder
        monkeypatch.setenv('HVTS_TABLE_CACHE', 'off')
        offline_cache.cache_folder.cache_clear()
        assert offline_cache.cache_folder() is None
    finally:
        offline_cache.cache_folder.cache_clear()


def test_the_ecu_tables_read_back_equal_a_fresh_computation(cache):
    """The project's own tables: the delay table and supply sensitivity of a valve read back
    from the disk are those computed without the cache (every field, bit for bit)."""
    from hvts_ros.ecu.feedforward import delay_table, supply_sensitivity
    p = replace(ValveParams(), supply_pressure=ValveParams().supply_pressure * 1.01)  # not in any other cache
    for fn in (delay_table, supply_sensitivity):
        fresh = fn.uncached(p)
        fn.cache_clear()
        fn(p)  # computed and written
        fn.cache_clear()
        read = fn(p)  # read back
        fn.cache_clear()
        assert pickle.dumps(read) == pickle.dumps(fresh), fn.__name__
    assert [len(list((cache / n).glob('*.pkl'))) for n in ('delay_table', 'supply_sensitivity')] == [1, 1]
