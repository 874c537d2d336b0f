"""The supply energy of an actuation split into throttling, friction, cushion, leakage and the
rest (model.energy): the parts, integrated from the samples, add up to the kernel's own
integral of p_s Q_s."""
import numpy as np
import pytest

from hvts_ros.model.energy import PARTS, energy_split
from hvts_ros.model.params import ValveParams
from hvts_ros.model.valve import Valve

pytestmark = pytest.mark.unit


def _actuation(params, phase=0.0, hold=None):
    v = Valve(params)
    t0 = 1e-3 + phase * params.dt
    v.command(t0, 'open')
    if hold is not None:
        v.command(t0 + hold, 'hold')
    v.command(t0 + 3.5e-3, 'close')
    return v.advance_to(0.02).samples


@pytest.mark.parametrize('phase', [0.0, 0.37, 0.81])
def test_the_parts_add_up_to_the_supply_energy(phase):
    p = ValveParams()
    e = energy_split(p, _actuation(p, phase))
    assert e['supply'] > 10.0
    assert abs(e['balance']) < 1e-4 * e['supply'], e
    # seat to seat: nothing stays stored, the dissipations are positive, throttling dominates
    assert abs(e['kinetic']) + abs(e['spring']) < 1e-6 * e['supply']
    assert all(e[k] >= 0.0 for k in ('throttling', 'friction', 'cushion', 'leakage'))
    assert e['throttling'] > 0.5 * e['supply']


def test_balance_converges_with_the_step():
    """The residual is the quadrature of the samples (trapezoid) against RK4's integral: it
    falls with the step."""
    b = [abs(energy_split(ValveParams(dt=dt), _actuation(ValveParams(dt=dt), 0.37))['balance'])
         for dt in (1e-5, 2.5e-6)]
    assert b[1] < 0.25 * b[0], b


def test_a_partial_lift_and_its_hold_balance_too():
    p = ValveParams()
    e = energy_split(p, _actuation(p, 0.5, hold=0.6e-3))
    assert abs(e['balance']) < 1e-4 * e['supply'], e


def test_without_cushions_the_seat_takes_the_impact():
    """cushion_length 0: no cushion energy; the valve lands harder and its contacts take more."""
    p = ValveParams()
    p0 = p.replace(cushion_length=0.0)
    with_c, without = energy_split(p, _actuation(p)), energy_split(p0, _actuation(p0))
    assert without['cushion'] == 0.0 and with_c['cushion'] > 0.5
    assert without['contacts'] > 2.0 * with_c['contacts']
    # a hard landing rings on the seat faster than the samples resolve: 0.3 % at the default dt
    assert abs(without['balance']) < 5e-3 * without['supply'], without
    assert set(PARTS) <= set(with_c)
