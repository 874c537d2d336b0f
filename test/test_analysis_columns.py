"""read_bag's sample columns (analysis._Columns), without DDS or a bag: batches read message by
message into one array per field, in sim-time order, whatever the order they arrived in and
across the growth of its arrays."""
from types import SimpleNamespace

import numpy as np
import pytest

from hvts_ros import analysis
from hvts_ros.analysis import STATE_FIELDS, BagError, _Columns

pytestmark = pytest.mark.unit


def _batch(first_sample, t0, n, rng):
    """A ValveState-like message: n samples from time t0, every field random but time."""
    m = SimpleNamespace(first_sample=first_sample, time=t0 + 1e-4 * np.arange(n))
    for f in STATE_FIELDS[1:]:
        setattr(m, f, rng.standard_normal(n))
    return m


def _expected(msgs):
    """The batches and columns by the definition: non-empty messages sorted by their first time
    (stable), each field's arrays joined."""
    msgs = sorted((m for m in msgs if len(m.time)), key=lambda m: m.time[0])
    return ([(m.first_sample, len(m.time)) for m in msgs],
            {f: np.concatenate([getattr(m, f) for m in msgs]) for f in STATE_FIELDS})


@pytest.mark.parametrize('capacity', [3, 65536])
def test_columns_keep_sim_time_order_across_growth(monkeypatch, capacity):
    monkeypatch.setattr(_Columns, 'CAPACITY', capacity)
    rng = np.random.default_rng(7)
    msgs = [_batch(20 * k, 2e-3 * k, 20, rng) for k in range(11)]
    msgs[3], msgs[8] = msgs[8], msgs[3]          # two batches that arrived out of order
    msgs.insert(5, _batch(0, 0.0, 0, rng))       # an empty batch (none of it kept)
    msgs.append(_batch(0, 1e-3, 7, rng))         # a restarted plant: from sample 0, mid-run in time
    cols = _Columns('cyl1_intake1', STATE_FIELDS)
    for m in msgs:
        cols.add(m)
    batches, columns = cols.finish()
    want_batches, want = _expected(msgs)
    assert batches == want_batches
    assert set(columns) == set(STATE_FIELDS)
    for f in STATE_FIELDS:
        np.testing.assert_array_equal(columns[f], want[f])
    assert np.all(np.diff(columns['time'][:20]) > 0)


def test_columns_in_order_are_joined_as_they_came(monkeypatch):
    monkeypatch.setattr(_Columns, 'CAPACITY', 2)
    rng = np.random.default_rng(1)
    msgs = [_batch(5 * k, 1e-3 * k, 5, rng) for k in range(5)]
    cols = _Columns('cyl1_intake1', STATE_FIELDS)
    for m in msgs:
        cols.add(m)
    batches, columns = cols.finish()
    assert batches == [(5 * k, 5) for k in range(5)]
    np.testing.assert_array_equal(columns['lift'], np.concatenate([m.lift for m in msgs]))


def test_a_valve_with_only_empty_batches_has_empty_columns():
    cols = _Columns('cyl1_intake1', STATE_FIELDS)
    cols.add(_batch(0, 0.0, 0, np.random.default_rng(0)))
    batches, columns = cols.finish()
    assert batches == [] and cols.last is None
    assert all(len(columns[f]) == 0 for f in STATE_FIELDS)



def test_a_batch_whose_fields_disagree_in_length_is_named():
    """A batch with fewer lift values than times (a foreign publisher's) is refused by name, not
    joined out of step with the times."""
    m = _batch(40, 0.0, 5, np.random.default_rng(2))
    m.lift = m.lift[:3]
    cols = _Columns('cyl2_exhaust1', STATE_FIELDS)
    with pytest.raises(BagError, match=r"sample 40 of 'cyl2_exhaust1'.*its 5 times.*lift 3"):
        cols.add(m)
