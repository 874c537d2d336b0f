"""Where the hydraulic energy of an actuation goes: the supply energy split into throttling in
the spool, friction, cushions, piston leakage, contacts and the rest, from a run's samples.

Power balance of the model (equations.rhs_range), term by term. The supply delivers p_s Q_s.
The distributor's four lands throttle Q_i over their pressure drops, the return lands deliver
p_T (Q_2 + Q_4) to the tank, and the rest enters the chambers:

    p_s Q_s = sum_i Q_i dp_i + p_T (Q_2 + Q_4) + p_A Q_A + p_B Q_B
    p_A Q_A + p_B Q_B = (A_1 p_A - A_2 p_B) v + Q_v (p_A - p_B) + p_A V_A/E_A dp_A/dt + p_B V_B/E_B dp_B/dt

(continuity (8)-(10) with leakage (11)); the piston force drives eq. (7):

    (A_1 p_A - A_2 p_B) v = d(m v^2/2)/dt + F_t v - F_cushion v + d(k y^2/2 + F_pre y)/dt
                            + (F_ext + A_rod p_amb) v - F_seat v + F_end v

(F_cushion = A_1 dp_A - A_2 dp_B, the cushions' pressure rise on the piston face: the power the
spear's annulus throttles, equations.cushion_pressures), so that the supply energy is the sum of:
throttling, friction F_t v, cushion -F_cushion v,
leakage Q_v (p_A - p_B), contacts (seat and end stop), tank return, external work, and the
changes of kinetic, spring and oil-compression energy. ``energy_split`` integrates each term
over the samples (trapezoid; the compression term along the pressures) independently of the
kernel's RK4 integral of p_s Q_s (the supply_energy state), so the balance checks the model's
power consistency (test/test_energy.py). Over an actuation from seat to seat the stored terms
nearly vanish and throttling dominates.
"""
from __future__ import annotations

import numpy as np

from . import equations as eq
from .integrator import C_ENERGY, C_LIFT, C_PA, C_PB, C_PS, C_SPOOL, C_T, C_VEL
from .params import ValveParams, bulk_modulus_at

PARTS = ('throttling', 'friction', 'cushion', 'leakage', 'contacts', 'tank_return', 'external_work',
         'kinetic', 'spring', 'compression')


def _trapz(f, t):
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t)))


def energy_split(params: ValveParams, samples: np.ndarray, f_ext: float | None = None) -> dict:
    """Energies [J] of PARTS over the samples (integrator.SAMPLE_COLUMNS, every grid step), with
    'supply' (the kernel's integral of p_s Q_s over the same span) and 'balance' (supply minus
    the sum of the parts)."""
    p = params
    pv = eq.pack(p)
    f_ext = p.external_force if f_ext is None else f_ext
    t, y, v = samples[:, C_T], samples[:, C_LIFT], samples[:, C_VEL]
    x, pa, pb, ps = samples[:, C_SPOOL], samples[:, C_PA], samples[:, C_PB], samples[:, C_PS]
    s = eq.rest_state(p)
    q = np.empty(eq.N_FLOWS)
    Q = np.empty((len(t), eq.N_FLOWS))
    for k in range(len(t)):
        s[eq.S_X], s[eq.S_PA], s[eq.S_PB], s[eq.S_PS], s[eq.S_Y], s[eq.S_V] = x[k], pa[k], pb[k], ps[k], y[k], v[k]
        eq.flows(s, pv, q)
        Q[k] = q
    pt = p.tank_pressure
    q1, q2, q3, q4, qv = Q[:, 0], Q[:, 1], Q[:, 2], Q[:, 3], Q[:, 6]
    friction = np.array([eq.stribeck_friction(vk, pv[eq.P_SIGMA], pv[eq.P_FC0], pv[eq.P_FS0], pv[eq.P_INV_VEPS],
                                              pv[eq.P_INV_CSTRIB]) for vk in v])
    dca, dcb = eq.cushion_pressures_at(p, y, v)
    cushion = p.area_a * dca - p.area_b * dcb  # the cushion pressures' force on the piston
    seat = np.array([eq.contact_force(-yk, -vk, p.seat_stiffness, p.seat_damping) for yk, vk in zip(y, v)])
    end = np.array([eq.contact_force(yk - p.valve_stroke, vk, p.end_stop_stiffness, p.end_stop_damping)
                    for yk, vk in zip(y, v)])
    out = dict(
        throttling=_trapz(q1 * (ps - pa) + q2 * (pa - pt) + q3 * (ps - pb) + q4 * (pb - pt), t),
        friction=_trapz(friction * v, t),
        cushion=_trapz(-cushion * v, t),
        leakage=_trapz(qv * (pa - pb), t),
        contacts=_trapz((end - seat) * v, t),
        tank_return=_trapz(pt * (q2 + q4), t),
        external_work=_trapz((f_ext + p.area_rod * p.ambient_pressure) * v, t),
        kinetic=0.5 * p.moving_mass * (v[-1] ** 2 - v[0] ** 2),
        spring=(0.5 * p.safety_spring_stiffness * (y[-1] ** 2 - y[0] ** 2)
                + p.safety_spring_preload * (y[-1] - y[0])),
        compression=_compression(p, pa, p.dead_volume_a + p.area_a * y)
        + _compression(p, pb, p.dead_volume_b + p.area_b * (p.valve_stroke - y)))
    out['supply'] = float(samples[-1, C_ENERGY] - samples[0, C_ENERGY])
    out['balance'] = out['supply'] - sum(out[k] for k in PARTS)
    return out


def _compression(p: ValveParams, pr: np.ndarray, vol: np.ndarray) -> float:
    """int p V / E(p) dp along the chamber's pressures [J] (trapezoid in p)."""
    e = np.array([bulk_modulus_at(x, p) for x in pr])
    g = pr * vol / e
    return float(np.sum(0.5 * (g[1:] + g[:-1]) * np.diff(pr)))
