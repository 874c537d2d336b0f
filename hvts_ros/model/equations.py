"""Right-hand side of the hydraulic valve timing system model, equation by equation.

The paper (``Mathematical model of the hydraulic valve timing system``) gives the
equations (1)-(12); this module implements (1)-(11) for one valve: a 4/3
zero-overlap distributor (spool driven by a solenoid, paper section 3.1) feeding a
single-rod actuator that moves the poppet valve (section 3.4).

State vector (``S_*`` indices), SI units:

====  ===========  =========================================================
 idx  name         meaning
====  ===========  =========================================================
 0    coil         normalised solenoid current i (-1 close .. +1 open) [1]
 1    x            spool position, + opens P->A and B->T [m]
 2    vx           spool velocity [m/s]
 3    y            valve lift, 0 on the seat, + open [m]
 4    v            valve velocity [m/s]
 5    p_a          absolute pressure in chamber A (opening side) [Pa]
 6    p_b          absolute pressure in chamber B (rod, closing side) [Pa]
 7    p_s          absolute supply pressure at the distributor [Pa]
 8    energy       hydraulic energy drawn from the supply, int p_s Q_s dt [J]
 9    command      active solenoid command u: +1 OPEN, -1 CLOSE, 0 HOLD;
                   not integrated (piecewise constant input kept in the state)
====  ===========  =========================================================

Corrections to the paper's equations, needed for an explicit fixed-step integrator
(each constant is a documented parameter of ``ValveParams``):

* (2) Stribeck friction: the paper writes exp(-v/c_s); it must be exp(-|v|/c_s)
  (otherwise the force explodes for negative v). sign(v) is replaced by
  tanh(v / friction_smoothing_velocity).
* (3) bulk modulus: log is log10 (so that E(p_odn) = E_0); E -> 0 as p -> 0, so
  pressures are absolute and E is evaluated at max(p, pressure_floor).
* (4)-(5) orifice flow: sign(dp) sqrt(|dp|) has an infinite slope at dp = 0; it is
  replaced by dp / (dp^2 + dp_t^2)^(1/4) (laminar below dp_t =
  laminar_transition_pressure, turbulent above; the relative error is below
  dp_t^2 / (4 dp^2), under 0.5 % for dp > 7 dp_t).
* (8)-(11) continuity: each chamber has its own volume V_A(y), V_B(y) and its own
  E(p_A), E(p_B); eq. (10)'s V/(2 E_0) d(dp)/dt is the symmetric linearisation of
  these two equations.
* (7) single-rod actuator: A_1 p_A - A_2 p_B with A_2 < A_1 (the paper's unequal
  lift and return slopes).

Everything in this module is compiled with numba (``nopython``, ``nogil``,
cached); ``rhs.py_func`` is the same code as plain Python, used by the
independent scipy reference in the tests and benchmarks.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .params import ValveParams

# state indices
S_COIL, S_X, S_VX, S_Y, S_V, S_PA, S_PB, S_PS, S_ENERGY, S_CMD = range(10)
N_STATE = 10
N_INTEGRATED = 9  # S_CMD is held constant between commands

STATE_NAMES = ('coil', 'spool_position', 'spool_velocity', 'lift', 'velocity',
               'p_a', 'p_b', 'p_supply', 'supply_energy', 'command')

# solenoid command values (match hvts_msgs/SolenoidCommand constants via COMMAND_U)
U_OPEN = 1.0
U_CLOSE = -1.0
U_HOLD = 0.0

# packed parameter vector indices (derived quantities precomputed once)
(P_PS_SET, P_PT, P_E0, P_PREF, P_PFLOOR, P_FLOWGAIN, P_W, P_DPT, P_KV, P_CS, P_GS,
 P_MS, P_XMAX, P_FSOL, P_TAU, P_KSP, P_CSP, P_KSTOP, P_CSTOP,
 P_A1, P_A2, P_STROKE, P_VA0, P_VB0, P_M, P_SIGMA, P_FC0, P_FS0, P_CSTRIB, P_VEPS,
 P_KSAFE, P_FSAFE, P_KSEAT, P_CSEAT, P_KEND, P_CEND, P_LCUSH, P_CCUSH,
 P_FEXT, P_KFF, P_FROD,
 # derived: reciprocals and products, so that the right-hand side multiplies instead of divides
 P_INV_TAU, P_INV_MS, P_INV_M, P_INV_CS, P_E_SLOPE, P_HALF_E0, P_INV_VEPS, P_INV_CSTRIB) = range(49)
N_PARAMS = 49


def pack(params: ValveParams) -> np.ndarray:
    """ValveParams -> float64 vector read by the compiled right-hand side."""
    p = params
    v = np.empty(N_PARAMS)
    v[P_PS_SET] = p.supply_pressure
    v[P_PT] = p.tank_pressure
    v[P_E0] = p.bulk_modulus
    v[P_PREF] = p.bulk_modulus_reference_pressure
    v[P_PFLOOR] = p.pressure_floor
    v[P_FLOWGAIN] = p.flow_gain
    v[P_W] = p.spool_port_width
    v[P_DPT] = p.laminar_transition_pressure
    v[P_KV] = p.leakage_coefficient
    v[P_CS] = p.supply_capacitance
    v[P_GS] = p.supply_conductance
    v[P_MS] = p.spool_mass
    v[P_XMAX] = p.spool_stroke
    v[P_FSOL] = p.solenoid_force
    v[P_TAU] = p.coil_time_constant
    v[P_KSP] = p.spool_spring_stiffness
    v[P_CSP] = p.spool_damping
    v[P_KSTOP] = p.spool_stop_stiffness
    v[P_CSTOP] = p.spool_stop_damping
    v[P_A1] = p.area_a
    v[P_A2] = p.area_b
    v[P_STROKE] = p.valve_stroke
    v[P_VA0] = p.dead_volume_a
    v[P_VB0] = p.dead_volume_b
    v[P_M] = p.moving_mass
    v[P_SIGMA] = p.viscous_friction
    v[P_FC0] = p.coulomb_friction
    v[P_FS0] = p.static_friction
    v[P_CSTRIB] = p.stribeck_velocity
    v[P_VEPS] = p.friction_smoothing_velocity
    v[P_KSAFE] = p.safety_spring_stiffness
    v[P_FSAFE] = p.safety_spring_preload
    v[P_KSEAT] = p.seat_stiffness
    v[P_CSEAT] = p.seat_damping
    v[P_KEND] = p.end_stop_stiffness
    v[P_CEND] = p.end_stop_damping
    v[P_LCUSH] = p.cushion_length
    v[P_CCUSH] = p.cushion_damping
    v[P_FEXT] = p.external_force
    # flow force gain 2 C_d w cos(theta) [N/(m*Pa)]; cos(pi/2) is 6e-17, so switch off exactly
    v[P_KFF] = 0.0 if p.flow_force_jet_angle >= math.pi / 2 else \
        2.0 * p.discharge_coefficient * p.spool_port_width * math.cos(p.flow_force_jet_angle)
    v[P_FROD] = p.area_rod * p.ambient_pressure
    v[P_INV_TAU] = 1.0 / p.coil_time_constant
    v[P_INV_MS] = 1.0 / p.spool_mass
    v[P_INV_M] = 1.0 / p.moving_mass
    v[P_INV_CS] = 1.0 / p.supply_capacitance
    v[P_E_SLOPE] = 99.0 / p.bulk_modulus_reference_pressure
    v[P_HALF_E0] = 0.5 * p.bulk_modulus
    v[P_INV_VEPS] = 1.0 / p.friction_smoothing_velocity
    v[P_INV_CSTRIB] = 1.0 / p.stribeck_velocity
    return v


# fast-math without 'nnan'/'ninf', so that the NaN/inf guard keeps working
_JIT = dict(nogil=True, cache=True, error_model='numpy',
            fastmath={'nsz', 'arcp', 'contract', 'afn', 'reassoc'})


@njit(**_JIT)
def bulk_modulus(p, pv):
    """Eq. (3): E(p) = 1/2 E_0 log10(99 p / p_odn + 1), p floored at pressure_floor [Pa].

    The floor is a smooth maximum, p_e = (p + sqrt(p^2 + 4 p_f^2)) / 2 (p_e = p_f at p = 0,
    p_e - p < p_f^2 / p above): a hard max(p, p_f) has a kink that costs RK4 its order
    wherever a chamber drains to the floor (HOLD at part lift).
    """
    pf = pv[P_PFLOOR]
    pe = 0.5 * (p + math.sqrt(p * p + 4.0 * pf * pf))
    return pv[P_HALF_E0] * math.log10(pv[P_E_SLOPE] * pe + 1.0)


@njit(**_JIT)
def orifice_root(dp, dpt):
    """sign(dp) sqrt(|dp|) of eqs. (4)-(5), regularised: dp / (dp^2 + dp_t^2)^(1/4) [Pa^0.5]."""
    return dp / math.sqrt(math.sqrt(dp * dp + dpt * dpt))


@njit(**_JIT)
def cushion_force(y, v, pv):
    """Cushioning (valve braking) at both ends of the stroke [N], positive opening.

    Paper section 3.4: the mechanical module of the actuator simulates "amortizations
    of the piston in the extreme positions"; conclusion 5: braking before the seat is
    required. Modelled, as in the paper, in the mechanical part: a damper whose
    coefficient rises smoothly (smoothstep) from 0 at cushion_length from an end to
    cushion_damping at the end, acting only while the valve moves toward that end
    (a check valve frees the way out). F = -c(d) v, continuous at v = 0.
    """
    lc = pv[P_LCUSH]
    if lc <= 0.0:
        return 0.0
    if v < 0.0:
        d = y
    elif v > 0.0:
        d = pv[P_STROKE] - y
    else:
        return 0.0
    if d >= lc:
        return 0.0
    if d <= 0.0:
        return -pv[P_CCUSH] * v
    sd = d / lc
    sd = sd * sd * (3.0 - 2.0 * sd)
    return -pv[P_CCUSH] * (1.0 - sd) * v


@njit(**_JIT)
def contact_force(penetration, approach_speed, k, lam):
    """Push-only Hunt-Crossley contact of a stop or seat [N]: F = d (k + lambda d').

    d = penetration > 0, d' = approach_speed. The force rises from 0 at first touch
    (no jump, unlike Kelvin-Voigt k d + c d'), and the damping lambda d makes the
    restitution e = 1 - 2 lambda v / (3 k) at impact speed v (Hunt & Crossley, J. Appl.
    Mech. 42, 1975). Its only non-smooth point is d = 0, which the integrator locates
    inside the step (integrator.py, contact onsets). Clamped at 0: it never pulls.
    """
    f = penetration * (k + lam * approach_speed)
    return f if f > 0.0 else 0.0


@njit(**_JIT)
def stribeck_friction(v, pv):
    """Eq. (2): F_t = sigma v + sign(v) [F_c0 + F_s0 exp(-|v|/c_s)] with sign -> tanh [N]."""
    return pv[P_SIGMA] * v + math.tanh(v * pv[P_INV_VEPS]) * (
        pv[P_FC0] + pv[P_FS0] * math.exp(-abs(v) * pv[P_INV_CSTRIB]))


@njit(**_JIT)
def flows(s, pv, out):
    """Eqs. (4)-(6) and (11): out = [Q_1, Q_2, Q_3, Q_4, Q_A, Q_B, Q_v, Q_supply] [m^3/s].

    Q_1: P->A, Q_2: A->T, Q_3: P->B, Q_4: B->T; Q_A = Q_1 - Q_2 and Q_B = Q_3 - Q_4 are the
    flows into the chambers; Q_v = K_v (p_A - p_B) the piston leakage from A to B;
    Q_supply = Q_1 + Q_3 is drawn from the supply. Eq. (6), sg(x) = x for x >= 0 and 0 for
    x < 0, gives the opening of each land: Q_1 and Q_4 carry sg(x), Q_2 and Q_3 sg(-x).
    """
    xmax = pv[P_XMAX]
    x = s[S_X]
    if x > xmax:
        x = xmax
    elif x < -xmax:
        x = -xmax
    k = pv[P_FLOWGAIN]
    w = pv[P_W]
    dpt = pv[P_DPT]
    pa = s[S_PA]
    pb = s[S_PB]
    ps = s[S_PS]
    pt = pv[P_PT]
    # zero overlap: for x > 0 only P->A and B->T are open, for x < 0 only A->T and P->B
    # (sg(x) or sg(-x) is 0), so only the two open orifices are evaluated
    kw = k * w
    if x > 0.0:
        q1 = kw * x * orifice_root(ps - pa, dpt)
        q4 = kw * x * orifice_root(pb - pt, dpt)
        q2 = 0.0
        q3 = 0.0
    elif x < 0.0:
        q2 = kw * -x * orifice_root(pa - pt, dpt)
        q3 = kw * -x * orifice_root(ps - pb, dpt)
        q1 = 0.0
        q4 = 0.0
    else:
        q1 = q2 = q3 = q4 = 0.0
    out[0] = q1
    out[1] = q2
    out[2] = q3
    out[3] = q4
    out[4] = q1 - q2
    out[5] = q3 - q4
    out[6] = pv[P_KV] * (pa - pb)
    out[7] = q1 + q3


@njit(**_JIT)
def chamber_volumes(y, pv):
    """V_A(y) = V_A0 + A_1 y and V_B(y) = V_B0 + A_2 (stroke - y) [m^3]."""
    return pv[P_VA0] + pv[P_A1] * y, pv[P_VB0] + pv[P_A2] * (pv[P_STROKE] - y)


@njit(**_JIT)
def valve_forces(y, v, pa, pb, pv, f_ext):
    """Net force on the moving valve assembly of eq. (7) [N], positive opening.

    A_1 p_A - A_2 p_B - A_rod p_amb - F_t(v) - F_zew - safety spring + cushions + seat
    contact + end stop. Pressures are absolute: the rod's outer end carries the ambient
    pressure, so a uniform pressure everywhere gives no force.
    """
    f = pv[P_A1] * pa - pv[P_A2] * pb - pv[P_FROD] - stribeck_friction(v, pv) - f_ext \
        + cushion_force(y, v, pv)
    f -= pv[P_KSAFE] * y + pv[P_FSAFE]
    if y < 0.0:  # valve seat
        f += contact_force(-y, -v, pv[P_KSEAT], pv[P_CSEAT])
    over = y - pv[P_STROKE]
    if over > 0.0:  # stroke end stop
        f -= contact_force(over, v, pv[P_KEND], pv[P_CEND])
    return f


@njit(**_JIT)
def spool_flow_force(x, pa, pb, ps, pv):
    """Steady-state flow ("hydrodynamic", paper section 2.1) force on the spool [N].

    Each open land carries a jet at angle theta whose reaction 2 C_d w |x| dp cos(theta)
    pulls the spool toward centre: for x > 0 the lands P->A and B->T, for x < 0 A->T and
    P->B. The pressure drops use the spool clamped to its stroke, as flows() does.
    """
    xmax = pv[P_XMAX]
    if x > xmax:
        x = xmax
    elif x < -xmax:
        x = -xmax
    if x > 0.0:
        return -pv[P_KFF] * x * ((ps - pa) + (pb - pv[P_PT]))
    if x < 0.0:
        return -pv[P_KFF] * x * ((pa - pv[P_PT]) + (ps - pb))
    return 0.0


@njit(**_JIT)
def rhs(s, pv, f_ext, ds, q):
    """ds = ds/dt of the state s (see module docstring); q is scratch for flows().

    Spool (section 3.1): coil lag di/dt = (u - i)/tau; m_s x'' = F_sol i - k x - c x'
    + flow force (section 2.1) + stop contact. Actuator (7) with the moving mass of (1); chambers by
    continuity (8): Q = Q_s + Q_h + Q_v, i.e. V/E(p) dp/dt = Q - A dy/dt - Q_v, with
    absorption (9) Q_h = A dy/dt and leakage (11). Supply line: C_s dp_s/dt =
    G_s (p_set - p_s) - Q_supply.
    """
    # spool mechanics (3.1)
    ds[S_COIL] = (s[S_CMD] - s[S_COIL]) * pv[P_INV_TAU]
    x = s[S_X]
    vx = s[S_VX]
    fs = pv[P_FSOL] * s[S_COIL] - pv[P_KSP] * x - pv[P_CSP] * vx
    xmax = pv[P_XMAX]
    if x > xmax:
        fs -= contact_force(x - xmax, vx, pv[P_KSTOP], pv[P_CSTOP])
    elif x < -xmax:
        fs += contact_force(-xmax - x, -vx, pv[P_KSTOP], pv[P_CSTOP])
    # distributor flows (4)-(6), leakage (11)
    flows(s, pv, q)
    y = s[S_Y]
    v = s[S_V]
    pa = s[S_PA]
    pb = s[S_PB]
    fs += spool_flow_force(x, pa, pb, s[S_PS], pv)
    ds[S_X] = vx
    ds[S_VX] = fs * pv[P_INV_MS]
    va, vb = chamber_volumes(y, pv)
    # continuity (8)-(10) per chamber with absorption (9)
    ds[S_PA] = bulk_modulus(pa, pv) / va * (q[4] - pv[P_A1] * v - q[6])
    ds[S_PB] = bulk_modulus(pb, pv) / vb * (q[5] + pv[P_A2] * v + q[6])
    # supply line
    ds[S_PS] = (pv[P_GS] * (pv[P_PS_SET] - s[S_PS]) - q[7]) * pv[P_INV_CS]
    ds[S_ENERGY] = s[S_PS] * q[7]
    # actuator motion (7) with the moving mass of (1)
    ds[S_Y] = v
    ds[S_V] = valve_forces(y, v, pa, pb, pv, f_ext) * pv[P_INV_M]
    ds[S_CMD] = 0.0


def rest_state(params: ValveParams, command: float = U_CLOSE) -> np.ndarray:
    """The valve at rest on its seat with the CLOSE command held (chamber B at p_s).

    Spool against its close stop, chamber A at tank pressure, seat compressed by
    the net closing force. This is the equilibrium of rhs() up to the steady
    piston leakage B -> A, which shifts p_A, p_B and p_s by under 500 Pa (tested).
    """
    p = params
    s = np.zeros(N_STATE)
    s[S_CMD] = command
    s[S_COIL] = command
    # spool: F_sol i - k x + stop = 0 on the stop side
    if command != 0.0:
        sgn = 1.0 if command > 0 else -1.0
        # F_sol sgn - k x - sgn k_stop (|x| - xmax) = 0 (no flow force: no flow at rest)
        s[S_X] = sgn * (p.solenoid_force + p.spool_stop_stiffness * p.spool_stroke) / (
            p.spool_spring_stiffness + p.spool_stop_stiffness)
    s[S_PS] = p.supply_pressure
    s[S_PA] = p.tank_pressure
    s[S_PB] = p.supply_pressure
    # seat: A1 pa - A2 pb - A_rod p_amb - F_pre - k_safe y - F_ext + k_seat (-y) = 0
    f = p.area_a * p.tank_pressure - p.area_b * p.supply_pressure \
        - p.area_rod * p.ambient_pressure - p.safety_spring_preload - p.external_force
    s[S_Y] = f / (p.seat_stiffness + p.safety_spring_stiffness)
    return s
