"""No oil in tension: eq. (3)'s modulus is taken at the pressure above the vapour pressure and
vanishes there, so that no chamber pressure goes below it; and the event record counts the
falls below the pressure where the paper's no-cavitation assumption fails. References: the
absolute zero of pressure and the vapour pressure (bounds no liquid passes), the oil volume
balance of the chamber written out here, scipy's Radau on the same right-hand side."""
import numpy as np
import pytest

from hvts_ros.figures import PISTON_DIAMETERS, fig13_params
from hvts_ros.model.integrator import C_PA, C_PB, C_T
from hvts_ros.model.params import ValveParams
from hvts_ros.model.reference import scenario_commands
from hvts_ros.model.valve import Valve


def _run(p, commands, t_end=0.012):
    v = Valve(p)
    for t, u in commands:
        v.command(t, u)
    return v.advance_to(t_end)


def _cases():
    p = ValveParams()
    yield 'hold', p, scenario_commands('hold', p.dt, 0.3)
    for d in PISTON_DIAMETERS[-2:]:  # the large pistons of Fig. 13 pull chamber B below 0 absolute
        for loaded in (False, True):
            yield f'D {d * 1e3:g} mm, {"valve" if loaded else "light"} spring', fig13_params(p, d, loaded), \
                [(1e-3, 'open'), (4.5e-3, 'close')]


def _hold_case():
    p = ValveParams()
    return p, scenario_commands('hold', p.dt, 0.3)


def test_a_hold_keeps_chamber_a_above_zero_absolute():
    """The issue's case: HOLD at partial lift took p_A to -44.7 kPa for 0.71 ms."""
    p, cmds = _hold_case()
    s = _run(p, cmds).samples
    assert np.minimum(s[:, C_PA], s[:, C_PB]).min() > 0.0


@pytest.mark.parametrize('d', PISTON_DIAMETERS[-2:])
def test_the_large_pistons_of_fig13_keep_their_chambers_above_zero_absolute(d):
    """Fig. 13's 12 and 14 mm pistons against a 250 N load reached -31 and -47 kPa."""
    p = ValveParams().replace(piston_diameter=d, rod_diameter=0.6 * d, external_force=250.0)
    s = _run(p, [(1e-3, 'open'), (4.5e-3, 'close')]).samples
    assert np.minimum(s[:, C_PA], s[:, C_PB]).min() > 0.0


def test_no_chamber_pressure_below_the_vapour_pressure():
    for name, p, cmds in _cases():
        s = _run(p, cmds).samples
        assert np.minimum(s[:, C_PA], s[:, C_PB]).min() >= p.vapour_pressure, name


def test_cavitation_is_counted_per_actuation():
    """The HOLD case falls below cavitation_pressure (the samples say so, independently of the
    monitor): its actuation counts at least one excursion; the paper's profile none."""
    p, cmds = _hold_case()
    a = _run(p, cmds)
    low = np.minimum(a.samples[:, C_PA], a.samples[:, C_PB]) < p.cavitation_pressure
    falls = int(np.count_nonzero(low[1:] & ~low[:-1]))
    assert falls >= 1
    assert a.events[0]['cavitation_count'] == falls
    plain = _run(p, [(1e-3, 'open'), (4.5e-3, 'close')])
    assert plain.events[0]['cavitation_count'] == 0
    assert np.minimum(plain.samples[:, C_PA], plain.samples[:, C_PB]).min() >= p.cavitation_pressure


def test_the_floor_follows_the_radau_reference():
    """Through the excursion toward the vapour pressure the RK4 run stays with scipy's Radau on
    the same right-hand side (rtol 1e-10): 0.1 % of p_s on the pressures."""
    from hvts_ros.model.reference import reference_run
    p, cmds = _hold_case()
    a = _run(p, cmds)
    ref = reference_run(p, cmds, t_end=0.012, t_grid=a.samples[:, C_T], method='Radau', rtol=1e-10)
    for c in (C_PA, C_PB):
        assert np.abs(a.samples[:, c] - ref.samples[:, c]).max() < 1e-3 * p.supply_pressure
