"""The shared supply rail integrated with its valves (model.valve.Rail): against an independent
scipy solution of the coupled ODE, its convergence order, its volume balance and its guards."""
import dataclasses

import numpy as np
import pytest

from hvts_ros.model import equations as eq
from hvts_ros.model.integrator import (CR_E_PUMP, CR_E_RELIEF, CR_P, CR_Q_PUMP, CR_Q_RELIEF, CR_T,
                                       C_LIFT, C_PS, STATUS_RAIL_BOUND)
from hvts_ros.model.params import ParameterError, RailParams, ValveParams
from hvts_ros.model.reference import rail_reference_run
from hvts_ros.model.valve import IntegrationError, RailBank, Valve

pytestmark = pytest.mark.unit

N = 3
T_END = 0.012
# a small accumulator, so that the rail pressure moves by about 1.5 % as the valves open
RAIL = RailParams(accumulator_volume=0.05e-3)


def _commands(seed=1):
    """Staggered OPEN/CLOSE pairs at random phases within a millisecond, one per valve."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(N):
        t0 = 1e-3 + rng.uniform(0.0, 1e-3)
        out.append([(t0, 'open'), (t0 + 3.5e-3, 'close')])
    return out


def _run(dt, cmds, rail=RAIL, n_steps=None):
    """(bank, (samples (valves, rows, cols), events per valve, rail samples)) of one run."""
    bank = RailBank(rail, dt)
    members = [bank.member(ValveParams(dt=dt)) for _ in cmds]
    for m, c in zip(members, cmds):
        for t, u in c:
            m.command(t, u)
    t_end = (n_steps or int(round(T_END / dt))) * dt
    runs = [m.advance_to(t_end) for m in members]
    return bank, (np.stack([a.samples for a in runs]), [a.events for a in runs], bank.take_rail_samples())


@pytest.fixture(scope='module')
def reference():
    cmds = _commands()
    t = np.arange(1, int(round(T_END / 60e-6)) + 1) * 60e-6  # grid points of every dt compared
    return cmds, t, rail_reference_run(RAIL, [ValveParams()] * N, cmds, t)


def _errors(dt, reference):
    cmds, t, (ref, rref) = reference
    _, (s, _, rs) = _run(dt, cmds)
    idx = np.round(t / dt).astype(int) - 1
    lift = max(np.abs(s[i, idx, C_LIFT] - ref[i, :, eq.S_Y]).max() for i in range(N))
    p_r = np.abs(rs[idx, CR_P] - rref[:, eq.R_P]).max()
    p_s = max(np.abs(s[i, idx, C_PS] - ref[i, :, eq.S_PS]).max() for i in range(N))
    return lift, p_r, p_s, rs


def test_rail_meets_the_coupled_reference_at_the_default_step(reference):
    lift, p_r, p_s, rs = _errors(ValveParams().dt, reference)
    dip = rs[0, CR_P] - rs[:, CR_P].min()
    assert dip > 1e5, dip  # the case does load the rail
    assert lift < 1e-6 and p_r < 1e-4 * dip and p_s < 1e-3 * ValveParams().supply_pressure, (lift, p_r, p_s)


def test_rail_converges_with_fourth_order(reference):
    e = [_errors(dt, reference)[:2] for dt in (12e-6, 6e-6, 3e-6)]
    for k in range(2):  # lift, rail pressure
        order = np.log2([e[0][k] / e[1][k], e[1][k] / e[2][k]])
        assert (order > 3.0).all(), (k, e, order)


def test_rail_volume_balance():
    """The oil the pump delivered, less the relief's and the lines' flows, is what the rail's
    oil and accumulator took up: int C_r(p) dp along the pressure path (C_r depends on p only)."""
    dt = ValveParams().dt
    r, (s, _, rs) = _run(dt, _commands(2))
    t, p = rs[:, CR_T], rs[:, CR_P]
    g = ValveParams().supply_conductance
    q_lines = sum(g * (p - s[i, :, C_PS]) for i in range(N))
    net = rs[:, CR_Q_PUMP] - rs[:, CR_Q_RELIEF] - q_lines
    delivered = np.sum(0.5 * (net[1:] + net[:-1]) * np.diff(t))
    c = np.array([eq.rail_flows(x, r.RP)[1] for x in p])
    stored = np.sum(0.5 * (c[1:] + c[:-1]) * np.diff(p))
    moved = np.sum(np.abs(net[1:]) * np.diff(t))
    assert abs(delivered - stored) < 1e-3 * moved, (delivered, stored, moved)
    # energies: the pump's is int p Q_pump dt, the relief's int p Q_relief dt
    e_pump = np.sum(0.5 * (p[1:] * rs[1:, CR_Q_PUMP] + p[:-1] * rs[:-1, CR_Q_PUMP]) * np.diff(t))
    assert abs((rs[-1, CR_E_PUMP] - rs[0, CR_E_PUMP]) - e_pump) < 1e-3 * e_pump
    assert rs[-1, CR_E_RELIEF] >= 0.0


def test_rail_at_rest_holds_its_steady_pressure():
    bank = RailBank(RAIL, ValveParams().dt)
    members = [bank.member(ValveParams()) for _ in range(2)]
    p0 = bank.pressure
    evs = [m.advance_to(0.05).events for m in members]
    rs = bank.take_rail_samples()
    assert evs == [[], []]
    assert np.abs(rs[:, CR_P] - p0).max() < 1e-4 * p0, np.abs(rs[:, CR_P] - p0).max()
    assert RAIL.pump_pressure - RAIL.pump_pressure_band < p0 < RAIL.relief_pressure


def test_a_stiff_rail_is_closer_to_a_constant_supply():
    """With a huge accumulator the rail barely moves: each valve then acts as one fed at the
    rail pressure through its line (a lone Valve at supply_pressure = p_r)."""
    big = RailParams(accumulator_volume=0.05)
    r, (s, evs, rs) = _run(ValveParams().dt, [[(1e-3, 'open'), (4.5e-3, 'close')]], rail=big)
    v = Valve(ValveParams(supply_pressure=r.steady_pressure()))
    v.command(1e-3, 'open')
    v.command(4.5e-3, 'close')
    a = v.advance_to(T_END)
    assert np.ptp(rs[:, CR_P]) < 2e4
    assert abs(evs[0][0]['t_open'] - a.events[0]['t_open']) < 2e-6
    assert abs(evs[0][0]['peak_lift'] - a.events[0]['peak_lift']) < 2e-6


def test_fixed_pump_against_a_closed_relief_trips_the_rail_guard():
    """A fixed-displacement pump with a relief valve that cannot pass its flow: the rail
    pressure runs away, and the guard stops every valve at the last good step."""
    runaway = RailParams(pump_control='flow', pump_flow=0.01, relief_conductance=1e-12,
                         accumulator_volume=0.0, rail_volume=1e-5)
    with pytest.raises(IntegrationError) as exc:
        _run(ValveParams().dt, [[(1e-3, 'open')]], rail=runaway, n_steps=20000)
    assert exc.value.status == STATUS_RAIL_BOUND


@pytest.mark.parametrize('name, value', [('pump_flow', -1.0), ('pump_control', 'swash'),
                                         ('accumulator_polytropic_index', 2.0),
                                         ('relief_pressure', 14e6)])
def test_bad_rail_parameters_are_refused_by_name(name, value):
    with pytest.raises(ParameterError) as exc:
        RailParams().replace(**{name: value}).validate()
    assert exc.value.name == name and repr(value) in str(exc.value)


def test_a_rail_too_stiff_for_the_step_is_refused():
    """No accumulator and a tiny rail: the lines' mode is beyond RK4's stability at dt."""
    stiff = RailParams(accumulator_volume=0.0, rail_volume=1e-6)
    bank = RailBank(stiff, ValveParams().dt)
    with pytest.raises(ParameterError) as exc:
        for _ in range(16):
            bank.member(ValveParams())
    assert exc.value.name == 'accumulator_volume' and 'stable' in str(exc.value)


def _on_grid(dt):
    """Commands on grid points: at the 5 ms ticks' boundaries (the calls' starts when chunked)
    and between them."""
    return [[(150 * dt, 'open'), (500 * dt, 'close')], [(500 * dt, 'open'), (850 * dt, 'close')],
            [(1000 * dt, 'open'), (1130 * dt, 'close')]]


@pytest.mark.parametrize('commands', [lambda dt: _commands(3), _on_grid], ids=['random', 'on grid points'])
def test_rail_members_are_chunk_and_order_independent(commands):
    """Five-millisecond ticks through the members in any order give, to the bit, the samples
    of one call: the rail's time is one, whichever member steps it. A command on a grid point
    acts from that point on, whether a call starts there or not."""
    dt = ValveParams().dt
    cmds = commands(dt)
    _, (whole, ev_whole, rail_whole) = _run(dt, cmds)
    bank = RailBank(RAIL, dt)
    members = [bank.member(ValveParams()) for _ in cmds]
    for m, c in zip(members, cmds):
        for t, u in c:
            m.command(t, u)
    parts = [[] for _ in members]
    rng = np.random.default_rng(0)
    for tick in range(1, int(np.ceil(T_END / 5e-3)) + 1):
        for i in rng.permutation(len(members)):
            parts[i].append(members[i].advance_to(min(tick * 5e-3, T_END)).samples)
    chunked = np.stack([np.concatenate(p) for p in parts])
    assert np.array_equal(chunked, whole)
    assert np.array_equal(bank.take_rail_samples(), rail_whole)


def test_late_command_takes_effect_at_the_rail_time():
    """A command queued for a time a peer has already stepped the rail past acts at the start of
    the rail's next step, the rail's time."""
    dt = ValveParams().dt
    bank = RailBank(RAIL, dt)
    a, b = bank.member(ValveParams()), bank.member(ValveParams())
    a.advance_to(5e-3)
    b.command(3e-3, 'open')  # b still stands at 0 (its share waits), the rail at 5 ms
    out = b.advance_to(5e-3)
    assert out.commands_applied == 0 and out.samples[-1, C_LIFT] <= 0.0
    out = b.advance_to(20e-3)
    assert out.commands_applied == 1
    lifted = out.samples[out.samples[:, C_LIFT] > 1e-5, 0]
    assert lifted[0] > 5e-3


def test_members_join_a_running_clock_and_a_new_run_together():
    """A container's plants join the clock one after the other (the first steps the rail, the
    second keeps the share that starts where it joins), and when the clock goes back each plant
    still sees its own old time until it jumps (a plant core detects the new run by it)."""
    dt = ValveParams().dt
    bank = RailBank(RAIL, dt)
    a, b = bank.member(ValveParams()), bank.member(ValveParams())
    a.jump_to(0.100)                      # the clock was running: join at its previous tick
    first = a.advance_to(0.105)
    b.jump_to(0.100)
    second = b.advance_to(0.105)
    assert len(first.samples) == len(second.samples) == 500 and a.k == b.k == 10500
    a.advance_to(0.110)
    b.advance_to(0.110)
    a.jump_to(0.005)                      # a new run: the clock went back
    a.reset()
    assert abs(b.t - 0.110) < 1e-12       # b has not seen it yet
    a.advance_to(0.010)
    b.jump_to(0.005)
    b.reset()
    out = b.advance_to(0.010)
    assert abs(a.t - 0.010) < 1e-12 and abs(b.t - 0.010) < 1e-12 and len(out.samples) == 500


def test_commands_queued_before_a_later_member_joins_are_kept():
    """Members join one by one before the first step (the rail settles anew each time): the
    commands the earlier ones queued meanwhile are still applied."""
    bank = RailBank(RailParams(), ValveParams().dt)
    first = bank.member(ValveParams())
    first.command(2e-3, 'open')
    second = bank.member(ValveParams())
    second.command(3e-3, 'open')
    for m in (first, second):
        out = m.advance_to(8e-3)
        assert out.commands_applied == 1
        assert out.samples[-1, C_LIFT] > 1e-3


def _rail_core(period):
    from hvts_ros.rail import RailCore
    core = RailCore(valve_ids=['cyl1_intake1'], publish_period=period)
    bank = core.bank_for(ValveParams().dt)
    m = bank.member(ValveParams(), 10)
    return core, m


@pytest.mark.parametrize('period, per_batch', [(0.0, 1), (0.02, 4)])
def test_rail_batches_every_publish_period_lose_no_sample(period, per_batch):
    """RailCore.take_batch: with publish_period 0 a batch after every 5 ms step, with 0.02 s one
    every 4 steps; the batches' samples follow each other without a gap or a repeat, and the
    partial batch comes out on a flush. A clock that goes back (a new run) first sends the old
    run's rows, on their own."""
    core, m = _rail_core(period)
    batches = []
    for k in range(1, 11):
        m.advance_to(k * 5e-3)
        b = core.take_batch()
        if b is not None:
            batches.append((k, b))
    assert [k for k, _ in batches] == list(range(per_batch, 11, per_batch))
    b = core.take_batch(flush=True)
    if b is not None:
        batches.append((11, b))
    t = np.concatenate([b.samples[:, 0] for _, b in batches])
    assert np.allclose(np.diff(t), 1e-4) and abs(t[-1] - 0.05) < 1e-9 and abs(t[0] - 1e-4) < 1e-9
    assert [b.first_sample for _, b in batches] == list(np.cumsum([0] + [len(b.samples) for _, b in batches])[:-1])
    # a new run: back to t = 0
    m.jump_to(0.0)
    m.reset()
    m.advance_to(5e-3)
    b1 = core.take_batch()
    if period > 0.0:
        assert b1 is None  # the new run's first step, not yet a batch
    m.advance_to(0.03)
    b2 = core.take_batch()
    assert b2 is not None and b2.samples[0, 0] > 0.0 and np.all(np.diff(b2.samples[:, 0]) > 0.0)


def test_rail_publish_period_out_of_range_is_refused():
    from hvts_ros.rail import RailCore
    for bad in (-0.01, 2.0, float('nan'), 'x'):
        with pytest.raises(ParameterError, match='publish_period'):
            RailCore(publish_period=bad)


@pytest.mark.parametrize('decimations', [(10,), (10, 20), (5,), (10, 3), (4, 6)])
def test_rail_batches_hold_every_tenth_grid_point_whatever_the_valves_sample(decimations):
    """The rail's batches hold every sample_decimation-th grid point, once each, whatever the
    members' own decimations (the kernel keeps the rows of their common divisor and the rail's:
    thinned where that is finer), with a member joining midway; min_pressure is the lowest of
    every row the kernel kept."""
    from hvts_ros.rail import RailCore
    core = RailCore(valve_ids=['cyl1_intake1', 'cyl1_intake2'])
    dt = ValveParams().dt
    bank = core.bank_for(dt)
    ms = [bank.member(ValveParams(), decimations[0])]
    ms[0].command(1e-3, 'open')
    rows, kept = [], []
    for k in range(1, 9):
        if k == 4 and len(decimations) > 1:
            ms.append(bank.member(ValveParams(), decimations[1], t0=ms[0].t))
        for m in ms:
            m.advance_to(k * 5e-3)
        b = core.take_batch()
        rows.append(b.samples)
    t = np.concatenate(rows)[:, CR_T]
    k = np.round(t / dt).astype(np.int64)
    assert np.array_equal(k, np.arange(10, 4001, 10)), decimations
    assert core.min_pressure <= np.concatenate(rows)[:, CR_P].min()
