"""Hydraulic end-of-stroke braking (paper section 3.4, conclusion 5): the cushions brake the
valve with oil pressure on the piston, seat it under 0.3 m/s over the paper's range of supply
pressures and the pistons of Fig. 13, and without them the valve lands at the paper's 3.2 m/s.
References: the samples' own velocity differentiated numerically (the force on the moving mass),
a static force balance with the orifice law for the creep onto the seat."""
import math

import numpy as np
import pytest

from hvts_ros.figures import PISTON_DIAMETERS, fig13_params
from hvts_ros.model.integrator import C_LIFT, C_PA, C_PB, C_T, C_VEL, SAMPLE_COLUMNS
from hvts_ros.model.params import ValveParams
from hvts_ros.model.simulate import simulate


@pytest.mark.parametrize('ps', [10e6, 15e6, 20e6, 25e6, 30e6])
def test_seating_velocity_within_0_3_m_s_from_10_to_30_mpa(ps):
    ev = simulate(ValveParams(supply_pressure=ps)).events
    assert len(ev) == 1
    assert ev[0]['seating_velocity'] <= 0.3, ev[0]['seating_velocity']


@pytest.mark.parametrize('loaded', [False, True])
@pytest.mark.parametrize('d', PISTON_DIAMETERS)
def test_seating_velocity_within_0_3_m_s_for_the_pistons_of_fig13(d, loaded):
    """Fig. 13's pistons (sized cushions, steel piston), with the light and the valve spring."""
    ev = simulate(fig13_params(ValveParams(), d, loaded)).events
    assert len(ev) == 1
    assert ev[0]['seating_velocity'] <= 0.3, ev[0]['seating_velocity']


def test_without_cushions_the_valve_seats_at_the_papers_3_2_m_s():
    """Conclusion 5: braking is required; the paper's valve lands at 3.20 m/s without it."""
    ev = simulate(ValveParams(cushion_length=0.0)).events
    assert ev[0]['seating_velocity'] == pytest.approx(3.2, abs=0.1)


@pytest.mark.parametrize('ps', [10e6, 15e6, 30e6])
def test_braking_within_1_mm_of_either_end_is_made_by_chamber_pressures(ps):
    """m dv/dt from the sampled velocity (central differences) at the largest decelerating force
    within 1 mm of either end, off the contacts, equals the oil's force on the piston faces
    (p_cushion_a, p_cushion_b) to within what friction and the safety spring can give."""
    p = ValveParams(supply_pressure=ps)
    s = simulate(p).samples
    ca, cb = SAMPLE_COLUMNS.index('p_cushion_a'), SAMPLE_COLUMNS.index('p_cushion_b')
    t, y, v = s[:, C_T], s[:, C_LIFT], s[:, C_VEL]
    m = p.moving_mass
    f_net = m * np.gradient(v, t)
    f_oil = p.area_a * s[:, ca] - p.area_b * s[:, cb] - p.area_rod * p.ambient_pressure
    bound = (p.coulomb_friction + p.static_friction + p.viscous_friction * np.abs(v)
             + p.safety_spring_preload + p.safety_spring_stiffness * y)
    for near_end, toward, face, chamber in (((y > 1e-5) & (y < 1e-3), v < 0.0, ca, C_PA),
                                            ((y > p.valve_stroke - 1e-3) & (y < p.valve_stroke - 1e-5), v > 0.0,
                                             cb, C_PB)):
        sel = np.nonzero(near_end & toward)[0]
        sel = sel[(sel > 0) & (sel < len(t) - 1)]
        decel = -np.sign(v[sel]) * f_net[sel]
        k = sel[np.argmax(decel)]
        assert decel.max() > 5.0 * bound[k]  # real braking, far beyond friction and spring
        assert abs(f_net[k] - f_oil[k]) <= 1.05 * bound[k] + 0.02 * abs(f_net[k]), (t[k], f_net[k], f_oil[k])
        # the braking pressure shows in the samples: the face pressure well above the chamber's
        assert s[k, face] - s[k, chamber] > 1e6


def test_creep_onto_the_seat_follows_the_bleed_orifice_and_the_force_balance():
    """At the seat the piston creeps through the bleed: the force balance on the piston (the
    closing side's pressure, the rod's ambient load and the spring preload against chamber A)
    sets the cushion pressure dp on A_1, and the orifice law A_1 v = C_d A_b sqrt(2 dp / rho)
    the velocity (within 15 %: friction and the remaining deceleration)."""
    p = ValveParams()
    run = simulate(p)
    s = run.samples
    t_seat = run.events[0]['t_seat']
    k = np.searchsorted(s[:, C_T], t_seat) - 1  # the last sample before touching
    dp = (p.area_b * s[k, C_PB] + p.area_rod * p.ambient_pressure + p.safety_spring_preload
          - p.area_a * s[k, C_PA]) / p.area_a
    v_orifice = p.discharge_coefficient * p.cushion_bleed_area * math.sqrt(2.0 * dp / p.oil_density) / p.area_a
    assert run.events[0]['seating_velocity'] == pytest.approx(v_orifice, rel=0.15)
