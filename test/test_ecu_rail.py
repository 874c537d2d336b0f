"""The ECU's feed-forward of the supply rail pressure: the delays' sensitivities to the supply
pressure from offline runs, the rail samples kept (bounded), the bias learned at the reference
pressure, and the lockstep core loop of 16 valves on one rail at 7000 and 3000 rpm."""
import math
import random
import statistics
from array import array
from dataclasses import replace

import numpy as np
import pytest

from hvts_ros import ecu as ecu_mod
from hvts_ros.core_engine import CoreEngine, RailEngine, deg_err
from hvts_ros.ecu import (RAIL_KEPT, EcuCore, RailTrack, held_supply_sensitivity, hold_delay, nominal_delays,
                          supply_sensitivity)
from hvts_ros.model.params import ValveParams
from hvts_ros.plant import PlantCore
from hvts_ros.rail import RailCore

pytestmark = pytest.mark.unit


def test_sensitivities_predict_the_delays_at_another_supply_pressure():
    """The slopes from p0 (1 +- 2 %) give the delays of an offline run at p0 - 0.5 MPa (the rail's
    start-up dip) within 1 us opening, 2 us closing; the closing slope is the one of the CLOSE time asked for."""
    p = ValveParams()
    s = supply_sensitivity(p)
    assert s.p_ref == p.supply_pressure
    assert -20e-12 < s.d_open < -5e-12          # [s/Pa]: about -10 us/MPa
    assert -150e-12 < s.close_at(0.1) < -40e-12  # about -84 us/MPa from full lift
    dp = -0.5e6
    low = replace(p, supply_pressure=p.supply_pressure + dp)
    for sw in (2.5e-3, 3.5e-3, 8e-3):
        d_open0, d_close0 = nominal_delays(p, sw)
        d_open, d_close = nominal_delays(low, sw)
        assert abs(d_open - (d_open0 + s.d_open * dp)) < 1e-6
        assert abs(d_close - (d_close0 + s.close_at(sw) * dp)) < 2e-6, sw  # (curvature: 1.8 us at 3.5 ms)
        assert abs(d_close - d_close0) > 5e-6  # (the rail pressure matters at this CLOSE time)


def test_held_sensitivities_predict_the_held_delays_at_another_supply_pressure():
    """A held valve (partial lift) closes from its lift with another slope than from full lift:
    the held table gives the delays of a run at p0 - 0.5 MPa within 2 us, where the full-lift
    slope misses by more than 10 us."""
    p = ValveParams()
    hs, s = held_supply_sensitivity(p), supply_sensitivity(p)
    dp = -0.5e6
    low = replace(p, supply_pressure=p.supply_pressure + dp)
    worst_full = 0.0
    for lift in (2e-3, 4e-3):
        d = hold_delay(lift, p).delay
        for close_at in (3e-3, 5e-3, 8e-3):
            (_, o0, c0), = ecu_mod._held_runs(p, [(d, close_at)])
            (_, o1, c1), = ecu_mod._held_runs(low, [(d, close_at)])
            assert abs(o1 - (o0 + hs.open_at(d) * dp)) < 1e-6
            assert abs(c1 - (c0 + hs.close_at(d, close_at) * dp)) < 2e-6, (lift, close_at)
            worst_full = max(worst_full, abs(c1 - (c0 + s.close_at(close_at) * dp)))
    assert worst_full > 10e-6


def test_rail_track_is_bounded_thinned_and_reads_the_level_under_the_ripple():
    tr = RailTrack(('cyl1_intake1',))
    period = 4e-3
    t = np.arange(1, 10 * RAIL_KEPT + 1) * 5e-5   # twice as dense as RAIL_THIN
    p = 14.5e6 + 2e4 * np.sin(2 * math.pi * t / period)
    for i in range(0, len(t), 37):
        tr.add(t[i:i + 37], p[i:i + 37])
    assert tr.hi - tr.lo == RAIL_KEPT and len(tr.t) == 2 * RAIL_KEPT
    kept = tr.t[tr.lo:tr.hi]
    assert np.all(np.diff(kept) > ecu_mod.RAIL_THIN - 1e-9) and kept[-1] == t[-2]
    assert math.isnan(tr.at(kept[0] - 1e-3)) and math.isnan(tr.at(t[-1] + 1e-3))
    assert abs(tr.at(kept[100]) - p[np.searchsorted(t, kept[100])]) < 1.0
    # the ripple left out of the level (a held pressure: no trend)
    assert abs(tr.predict(kept[-1], kept[-1] + 0.03, period) - 14.5e6) < 500.0
    # a falling rail: the trend extrapolated, decaying
    tr = RailTrack(('cyl1_intake1',))
    tr.add(t[:400], 15e6 - 10e6 * t[:400])  # -10 MPa/s
    t1 = t[398]  # (thinned: every other sample kept)
    want = 15e6 - 10e6 * t1 - 10e6 * ecu_mod.RAIL_TREND_TIME * (1 - math.exp(-0.02 / ecu_mod.RAIL_TREND_TIME))
    assert abs(tr.predict(t1, t1 + 0.02, period) - want) < 1000.0  # (half a kept sample spacing: 500 Pa)
    tr.add([1e-3], [15e6])  # the clock went back: a new run
    assert tr.hi - tr.lo == 1


def test_rail_track_keeps_the_samples_its_rule_keeps_in_batches_of_every_kind():
    """RailTrack.add against its rule, applied sample by sample here: a sample not finite or not
    positive is dropped, one closer than RAIL_THIN after the last kept is dropped, one behind it
    starts a new run. Random batches, clean ones (taken in at once) and ones with a nan, an
    inf, a zero or negative pressure, a step back, a time too close or a repeated one."""
    rnd = random.Random(7)
    thin = ecu_mod.RAIL_THIN
    for trial in range(200):
        tr, kept, t = RailTrack(('cyl1_intake1',)), [], 1.0
        for _ in range(rnd.randint(1, 6)):
            n = rnd.randint(1, 12)
            ts = [t + thin * (i + 1) * rnd.choice((1.0, 1.0, 1.5)) for i in range(n)]
            ps = [rnd.uniform(1e7, 2e7) for _ in range(n)]
            j = rnd.randrange(n)
            fault = rnd.choice(('none', 'none', 'nan_t', 'inf_t', '-inf_t', 'nan_p', 'inf_p', 'zero_p', 'neg_p',
                                'back', 'close', 'same'))
            if fault.endswith('_t'):
                ts[j] = {'nan_t': math.nan, 'inf_t': math.inf, '-inf_t': -math.inf}[fault]
            elif fault.endswith('_p'):
                ps[j] = {'nan_p': math.nan, 'inf_p': math.inf, 'zero_p': 0.0, 'neg_p': -1.0}[fault]
            elif fault == 'back':
                ts[j] -= 0.5
            elif fault == 'close' and j:
                ts[j] = ts[j - 1] + 0.5 * thin
            elif fault == 'same' and j:
                ts[j] = ts[j - 1]
            tr.add(np.array(ts), np.array(ps))
            for a, b in zip(ts, ps):  # the rule
                if not (math.isfinite(a) and math.isfinite(b) and b > 0.0):
                    continue
                if kept and a < kept[-1][0] - 1e-9:
                    kept = []
                elif kept and a < kept[-1][0] + thin - 1e-9:
                    continue
                kept.append((a, b))
            t = max([a for a in ts if math.isfinite(a)] + [t])
        assert list(zip(tr.t[tr.lo:tr.hi], tr.p[tr.lo:tr.hi])) == kept, trial


def test_the_rails_the_ecu_keeps_are_those_each_batch_names():
    """EcuCore.on_rail (which attaches a rail's valves only when its batch names others than the
    last) against rail_track.attach_rail at every batch: random batches of two rails naming
    random sets of the valves (the same set again, one moved to the other rail and back, none,
    a stranger): the same rails, tracks, valve rails and sensitivities, and samples."""
    from hvts_ros.ecu.rail_track import attach_rail
    rnd = random.Random(3)
    ours = list(EcuCore(1, 4).valves)
    sets = [ours, ours, ours[:2], ours[2:], [ours[0], 'cyl9_intake1'], [], ours[1:]]
    for trial in range(20):
        a, b = EcuCore(1, 4), EcuCore(1, 4)
        t = 0.0
        for _ in range(40):
            rail, ids = rnd.choice(('left', 'right')), list(rnd.choice(sets + [sets[0]] * 4))
            t += 1e-3
            a.on_rail(rail, ids, [t], [1.5e7])
            track = attach_rail(b.rails, b.valves, rail, ids)
            if track is not None:
                track.add([t], [1.5e7])
            assert {r: (tr.valve_ids, list(tr.t[tr.lo:tr.hi])) for r, tr in a.rails.items()} == \
                   {r: (tr.valve_ids, list(tr.t[tr.lo:tr.hi])) for r, tr in b.rails.items()}, trial
            assert [(v.rail, v.sens) for v in a.valves.values()] == [(v.rail, v.sens) for v in b.valves.values()]
    # valve ids given once as an iterator, as an array, as a tuple: as a list
    for given in (lambda ids: iter(ids), np.array, tuple):
        a = EcuCore(1, 4)
        a.on_rail('left', given(ours[:2]), [1e-3], [1.5e7])
        a.on_rail('left', given(ours[:2]), [2e-3], [1.5e7])
        assert a.rails['left'].valve_ids == tuple(ours[:2]) and a.rails['left'].hi - a.rails['left'].lo == 2
        a.on_rail('left', given([]), [3e-3], [1.5e7])
        assert not a.rails and a.valves[ours[0]].rail is None


def _supplied_at(p_supply, ff, cycles=6, rpm=5000):
    """A cylinder whose plants' supply holds p_supply, which the ECU reads as a rail's pressure
    (a stiff rail): (ECU, events)."""
    eng = CoreEngine(rpm=rpm, rail_feedforward=ff)
    for v in eng.plants:
        eng.plants[v] = PlantCore(v, replace(ValveParams(), supply_pressure=p_supply))
    ids = list(eng.ecu.valves)
    while eng.cycle < cycles:
        eng.step()
        eng.ecu.on_rail('rail', ids, [eng.t - 1e-4, eng.t], [p_supply, p_supply])
    return eng.ecu, eng.events


def test_bias_is_learned_at_the_reference_pressure():
    """A supply 0.5 MPa below the feed-forward's: with the rail pressure the bias stays the
    model's error (under 2 us) and the timing is right from each valve's second actuation (the
    first is commanded at t = 0, before any rail sample: 1.3 deg late); without it the closing
    bias takes up the pressure's share (about 40 us)."""
    ecu, events = _supplied_at(14.5e6, True)
    for v in ecu.valves.values():
        assert v.rail == 'rail' and abs(v.bias_open) < 1e-6 and abs(v.bias_close) < 2e-6, v.valve_id
    later = [e for vid in ecu.valves for e in sorted((e for e in events if e.valve_id == vid),
                                                     key=lambda e: e.open_command_time)[1:]]
    assert len(later) >= 8
    assert max(max(abs(deg_err(e.opening_angle, e.target_opening_angle)),
                   abs(deg_err(e.closing_angle, e.target_closing_angle))) for e in later) < 0.05
    ecu, _ = _supplied_at(14.5e6, False)
    assert not ecu.rails
    for v in ecu.valves.values():
        assert v.rail is None and v.bias_close > 30e-6, v.valve_id


def test_without_rail_samples_nothing_changes():
    """An ECU that gets no rail samples, or samples of a rail feeding none of its valves, sends
    the commands of one that ignores rails."""
    runs = []
    for ff, foreign in ((False, False), (True, False), (True, True)):
        eng = CoreEngine(rpm=4000, rail_feedforward=ff)
        for _ in range(int(0.15 / eng.tick)):
            eng.step()
            if foreign:
                eng.ecu.on_rail('rail9', ['cyl9_intake1'], [eng.t], [13e6])
        assert not eng.ecu.rails
        runs.append([(c.valve_id, c.command, c.execution_time) for c in eng.commands])
    assert runs[0] == runs[1] == runs[2] and len(runs[0]) > 20


def test_valves_follow_the_rail_that_names_them():
    ecu = EcuCore(1, 2)
    a, b = 'cyl1_intake1', 'cyl1_exhaust1'
    ecu.on_rail('left', [a, b, 'cyl7_intake1'], [1e-4], [14.9e6])
    assert sorted(ecu.rails) == ['left'] and ecu.rails['left'].valve_ids == (a, b)
    ecu.on_rail('right', [b], [1e-4], [14.7e6])  # b moved to another rail
    assert ecu.valves[b].rail == 'right' and ecu.rails['left'].valve_ids == (a,)
    ecu.on_rail('left', [], [2e-4], [14.9e6])    # a rail feeding none of ours any more
    assert sorted(ecu.rails) == ['right'] and ecu.valves[a].rail is None and ecu.valves[a].sens is None
    assert dict(ecu.health()[2])['rail_pressure_pa/right'] == '14700000'


def _rail_run(rpm, seed, ff=True, cycles=8, phase=False):
    """Worst and median timing error from cycle 2 [deg] of the 16-valve engine on one rail with
    a random tick, the crank starting at 0 (as crank_node does) or at a random angle (phase)."""
    rnd = random.Random(seed)
    eng = RailEngine(EcuCore(4, 4, rail_feedforward=ff), rpm=rpm, tick=rnd.uniform(3e-3, 5e-3))
    eng.angle = rnd.uniform(0.0, 2 * math.pi) if phase else 0.0
    eng.run_cycles(cycles)
    errs = [max(abs(deg_err(e.opening_angle, e.target_opening_angle)),
                abs(deg_err(e.closing_angle, e.target_closing_angle))) for e in eng.events if e.cycle >= 2]
    assert len(errs) >= 16 * (cycles - 3)
    return max(errs), statistics.median(errs)


@pytest.mark.parametrize('rpm', [7000, 3000])
def test_timing_on_a_rail_within_a_degree_from_cycle_2(rpm):
    res = [_rail_run(rpm, seed) for seed in (1, 2)]
    print(f'{rpm} rpm on one rail, worst / median timing error from cycle 2 per seed [deg]:',
          ', '.join(f'{w:.3f} / {m:.3f}' for w, m in res))
    assert max(w for w, _ in res) <= 1.0


def test_partial_lift_on_a_rail():
    """Intake 3 mm, exhaust 4 mm at 7000 rpm on one rail: timing within 0.5 deg from cycle 2 (0.49
    without the rail feed-forward, 1.10 with the full-lift sensitivities), lift within 0.1 mm."""
    lift = {'intake_lift': [3e-3] * 4, 'exhaust_lift': [4e-3] * 4}
    eng = RailEngine(EcuCore(4, 4, timing_map=lift), rpm=7000)
    eng.run_cycles(8)
    late = [e for e in eng.events if e.cycle >= 2]
    assert len(late) >= 16 * 5 and all(e.target_lift > 0 for e in late)
    worst = max(max(abs(deg_err(e.opening_angle, e.target_opening_angle)),
                    abs(deg_err(e.closing_angle, e.target_closing_angle))) for e in late)
    print(f'partial lift on one rail at 7000 rpm: worst timing error from cycle 2 {worst:.3f} deg')
    assert worst <= 0.5
    assert max(abs(e.peak_lift - e.target_lift) for e in late) < 0.1e-3


def test_timing_on_a_rail_misses_a_degree_without_the_rail_feedforward():
    """The same run without the rail pressure: the start-up transient of the rail (0.5 MPa in
    the first cycles) shifts the closing by more than the closed loop follows."""
    worst, median = _rail_run(7000, 1, ff=False)
    print(f'7000 rpm on one rail without the rail feed-forward: worst / median {worst:.3f} / {median:.3f} deg')
    assert worst > 1.0


def test_supply_loss_on_a_rail_cuts_the_valve_off_the_rail():
    """The injected fault supply_loss of a rail-fed valve cuts its supply line off the rail (the
    rail's pressure is not the valve's to lower): its distributor drains the oil left in the line
    until the ECU raises supply_pressure_low for that valve alone, the rail and the other valve
    run on, a change of another parameter keeps the line cut, and clearing the fault refills it.
    The fault at start does the same; the valve's guard bounds keep the rail's set point."""
    from hvts_ros.model.equations import P_GS, P_PS_SET, S_PS
    eng = RailEngine(EcuCore(1, 2), rpm=3000)
    eng.run_cycles(1)
    sick, well = eng.plants['cyl1_intake1'], eng.plants['cyl1_exhaust1']
    sick.configure({'fault': 'supply_loss'})
    sick.configure({'viscous_friction': sick.params.viscous_friction * 1.01})
    eng.run_cycles(10)
    assert sick.valve.state[S_PS] < 10e6 < 14e6 < well.valve.state[S_PS], (sick.valve.state[S_PS], well.valve.state[S_PS])
    assert eng.rail.bank.pressure > 14e6
    assert {k: set(d) for k, d in eng.ecu.faults.items()} == {'supply_pressure_low': {'cyl1_intake1'}}
    assert sick.valve.pv[P_PS_SET] == ValveParams().supply_pressure
    sick.configure({'fault': 'none'})
    eng.run_cycles(2)
    assert sick.valve.state[S_PS] > 14e6
    rail = RailCore()
    p = PlantCore('cyl1_intake1', bank=rail.bank_for(ValveParams().dt), fault='supply_loss')
    assert (p.valve.pv[P_GS], p.valve.pv[P_PS_SET]) == (0.0, ValveParams().supply_pressure)


@pytest.mark.parametrize('rpm', [7500, 7700, 7740])
def test_timing_on_a_rail_within_a_degree_from_cycle_2_up_to_the_full_lift_limit(rpm):
    """Between 7500 rpm and the full-lift limit (7740 rpm) the valves close just after they reach
    their stroke, where the closing delay rises almost as fast as the time from OPEN to CLOSE and
    moves with the supply pressure far from linearly; the rail's start-up dip (to 14.4 MPa in
    cycles 2-4) made those cycles miss 1 deg (2.3 deg at 7700 rpm). With the delay solved for its
    CLOSE time (ValveSchedule.close_delay) and the closing table over the supply pressure
    (SupplySensitivity.close_share): every event from cycle 2 within 1 deg."""
    eng = RailEngine(EcuCore(4, 4), rpm=rpm)
    eng.run_cycles(7)
    late = [e for e in eng.events if e.cycle >= 2]
    assert len(late) >= 16 * 4 and min(eng.rail.min_pressure, 15e6) < 14.5e6  # (the dip is there)
    worst = max(max(abs(deg_err(e.opening_angle, e.target_opening_angle)),
                    abs(deg_err(e.closing_angle, e.target_closing_angle))) for e in late)
    print(f'{rpm} rpm on one rail: worst timing error from cycle 2 {worst:.3f} deg')
    assert worst <= 1.0


def test_the_closing_delay_is_solved_for_its_close_time_where_it_is_steep():
    """d = D(t_close - d - OPEN time) to a nanosecond where D is steepest (the valve just reaching
    its stroke, 2.9-3.0 ms from OPEN to CLOSE), on a rail 0.6 MPa below the reference."""
    v = EcuCore(1, 2).valves['cyl1_exhaust1']
    v.rail, v.sens = 'rail', supply_sensitivity(v.params)
    v.dp_close = -0.6e6
    v.open_exec = 0.0
    for t_close in np.arange(6.5e-3, 6.9e-3, 0.02e-3):
        d = v.close_delay(t_close)
        open_for = t_close - d
        assert abs(d - (v.close_delay0(open_for) + v.rail_close(open_for))) < 1e-9, t_close


@pytest.mark.parametrize('gas_load', ['none', 'wiebe'])
def test_the_closing_delay_is_solved_to_a_nanosecond_over_close_times_and_rail_pressures(gas_load):
    """close_delay's fixed-point and secant steps solve d = D(t_close - d - OPEN time) to a
    nanosecond for every valve kind, CLOSE times from 2.5 ms (before the valve reaches its
    stroke) to 14 ms after the OPEN and rail pressures 2 MPa below to 1 MPa above the
    reference, with and without the gas loads (the equation close_delay builds, asked again at
    its answer): g(d) = d - D(...) within a nanosecond of 0, or, where D jumps (the edge of the
    closing table over the supply pressure) and g steps over 0, g changing sign within 2 ns of
    the answer."""
    ecu = EcuCore(1, 2, gas_load=gas_load)
    ecu.on_crank(0.0, 0.0, 7000 * math.pi / 30, 7000 * math.pi / 30)  # (the map weights at 7000 rpm)
    worst = 0.0
    for v in ecu.valves.values():
        v.rail, v.sens = 'rail', supply_sensitivity(v.params)
        v.open_exec, v.open_hold = 0.0, math.nan
        for dp in (-2e6, -0.6e6, 0.0, 0.3e6, 1e6):
            v.dp_close = dp
            equation = v._close_equation()
            for t_close in np.arange(2.5e-3, 14e-3, 0.037e-3):
                d = v.close_delay(t_close)
                g = abs(d - equation(t_close - d))
                jump = (d - 2e-9) - equation(t_close - d + 2e-9) < 0.0 < (d + 2e-9) - equation(t_close - d - 2e-9)
                if not jump:
                    worst = max(worst, g)
    assert worst < 1e-9, worst


def test_the_closing_table_gives_the_delays_at_another_supply_pressure_where_the_slope_does_not():
    """Where the valve just reaches its stroke the closing delay at p0 - 3 % (between the
    table's pressures) differs from the slope's prediction by up to 40 us; the table is within
    10 us there."""
    p = ValveParams()
    s = supply_sensitivity(p)
    worst_table = worst_slope = 0.0
    for sw in np.arange(2.805e-3, 3.0e-3, 0.013e-3):
        (_, c0), (_, c) = nominal_delays(p, sw), nominal_delays(replace(p, supply_pressure=14.55e6), sw)
        dp = 14.55e6 - p.supply_pressure
        worst_table = max(worst_table, abs(c - c0 - s.close_share(sw, dp)))
        worst_slope = max(worst_slope, abs(c - c0 - s.close_at(sw) * dp))
    assert worst_table < 10e-6 < 30e-6 < worst_slope, (worst_table, worst_slope)
    assert s.close_share(12e-3, dp) == s.close_at(12e-3) * dp  # (outside the table: the slope)


def test_rail_track_at_is_numpys_interp_to_the_bit():
    """RailTrack.at gives np.interp's float over the samples kept: on each sample, between two,
    at the ends, just inside them, and nan outside (random thinned rails, after the track has
    moved its window)."""
    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 50, 3 * RAIL_KEPT):
        tr = RailTrack(('cyl1_intake1',))
        t = np.cumsum(rng.uniform(1.0, 3.0, n)) * ecu_mod.RAIL_THIN
        p = rng.uniform(1e7, 2e7, n)
        for i in range(0, n, 97):
            tr.add(t[i:i + 97], p[i:i + 97])
        ts, ps = tr.t[tr.lo:tr.hi], tr.p[tr.lo:tr.hi]
        xs = list(ts) + [float(np.nextafter(ts[0], math.inf)), float(np.nextafter(ts[-1], -math.inf))]
        xs += [float(x) for x in rng.uniform(ts[0], ts[-1], 300)] + [float(0.5 * (a + b)) for a, b in zip(ts, ts[1:])][:200]
        for x in (x for x in xs if ts[0] <= x <= ts[-1]):
            assert tr.at(x) == float(np.interp(x, ts, ps)), (n, x)
        assert math.isnan(tr.at(float(ts[0]) - 1e-9)) and math.isnan(tr.at(float(ts[-1]) + 1e-9))
    assert math.isnan(RailTrack(('cyl1_intake1',)).at(0.0))
    x = np.float32(0.5 * (ts[0] + ts[1]))  # (another float type: in float64, as np.interp)
    assert tr.at(x) == float(np.interp(float(x), ts, ps)) and type(tr.at(x)) is float


def test_interp_is_numpys_to_the_bit():
    """feedforward.interp, the ECU's scalar interpolation of its delay tables, gives np.interp's
    float for points inside, on, between and outside the table's abscissae (random tables, the
    default delay table too)."""
    from hvts_ros.ecu.feedforward import SWITCHING_GRID, delay_table, interp
    rng = np.random.default_rng(7)
    tables = [(SWITCHING_GRID, delay_table(None).d_close)]
    for n in (2, 3, 17):
        xp = tuple(float(x) for x in np.sort(rng.uniform(-1.0, 1.0, n)))
        tables.append((xp, tuple(float(y) for y in rng.normal(0.0, 1e-3, n))))
    for xp, fp in tables:
        xs = list(xp) + [xp[0] - 1.0, xp[-1] + 1.0] + [float(x) for x in rng.uniform(xp[0] - 0.1, xp[-1] + 0.1, 500)]
        xs += [0.5 * (a + b) for a, b in zip(xp, xp[1:])] + [float(np.nextafter(x, math.inf)) for x in xp]
        for x in xs:
            want = float(np.interp(x, np.array(xp), np.array(fp)))
            assert interp(x, xp, fp) == want, (x, xp)
    assert math.isnan(interp(math.nan, *tables[0]))


def test_rail_track_means_sum_in_numpys_order_to_the_bit():
    """rail_track._pairwise_sum, the sum of the rail means, gives np.add.reduce's float on
    random slices of every length up to three of its blocks (short runs, the eight partial sums,
    the halving), and the level RailTrack.predict reads is ndarray.mean over the samples of the
    last period."""
    from hvts_ros.ecu.rail_track import _pairwise_sum
    rng = np.random.default_rng(11)
    for n in list(range(1, 140)) + [int(x) for x in rng.integers(140, 400, 60)]:
        a = rng.normal(1.45e7, 3e5, n + 7) * rng.choice((1.0, 1e-3, 1e3), n + 7)
        lo = int(rng.integers(0, 8))
        assert _pairwise_sum(array('d', a), lo, n) == float(np.add.reduce(a[lo:lo + n])), n
    tr = RailTrack(('cyl1_intake1',))
    t = np.cumsum(rng.uniform(1.0, 1.5, 900)) * ecu_mod.RAIL_THIN
    p = rng.uniform(1.4e7, 1.5e7, 900)
    tr.add(array('d', t), array('d', p))  # (array('d'): taken in as it is)
    assert list(tr.t[tr.lo:tr.hi]) == list(t)
    period = 7e-3
    for known in rng.uniform(t[0], t[-1], 50):
        k = int(np.searchsorted(t, known, side='right'))
        t1 = t[k - 1]
        a = int(np.searchsorted(t, t1 - period, side='right'))
        assert tr._level_and_trend(float(known), period)[1] == float(p[a:k].mean()), known


def test_rail_batches_stamped_out_of_the_clocks_reach_are_refused_and_change_nothing():
    """A hostile peer's RailState batches beside the rail's own (7000 rpm, one rail, every third
    tick): one sample 1e6 s after the clock, one 10 s before it, and a copy of the rail's own last
    samples with one more 1 s after. Each is refused whole and counted (rail_batches_refused, in
    the hvts/ecu values), and the ECU sends the same commands as without them: kept, the first
    two would end the track's run and its history each time (the worst timing error from cycle 10
    went from 0.04 to 0.95 deg)."""
    from hvts_ros.core_engine import RailEngine

    def run(hostile):
        ecu = EcuCore(4, 4, epoch=1)
        ecu.prepare_rails()
        eng = RailEngine(ecu, rpm=7000.0)
        step, injected = eng.step, [0]

        def hostile_step():
            step()
            injected[0] += 1
            k = injected[0]
            if hostile and k % 3 == 0:
                tr = ecu.rails['rail']
                ts, ps = list(tr.t[tr.hi - 5:tr.hi]), list(tr.p[tr.hi - 5:tr.hi])
                ecu.on_rail('rail', list(ecu.valves), *([[eng.t + 1e6], [1.45e7]], [[eng.t - 10.0], [1.45e7]],
                                                         [ts + [eng.t + 1.0], ps + [1.45e7]])[k // 3 % 3])
        eng.step = hostile_step
        eng.run_cycles(12)
        return ecu, [(c.valve_id, int(c.command), c.execution_time, c.sequence) for c in eng.commands], injected[0]

    clean, want, _ = run(False)
    ecu, got, ticks = run(True)
    assert clean.rail_batches_refused == 0 and ecu.rail_batches_refused == ticks // 3 > 10
    assert got == want
    assert dict(ecu.health()[2])['rail_batches_refused'] == str(ticks // 3)
