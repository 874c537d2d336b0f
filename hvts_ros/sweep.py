"""`hvts sweep`: the hydraulic valve against a camshaft over engine speed (the paper's
conclusion), or over one valve parameter at a fixed speed (the abstract's claim).

For each speed and valve type (intake, exhaust) one actuation is simulated offline with the
physics core, exactly as the engine runs it at constant speed: the commands are timed by the
ECU's feed-forward (ecu.ValveSchedule: OPEN the opening delay before the map's opening angle,
CLOSE the closing delay before its closing angle, both angles interpolated in the timing
map at that speed), so that the lift crosses the timing threshold at the map's angles. Each
valve is fed by its own supply line (the paper's model, `--rail none`), so that one valve
per type is exact for such an engine; a shared rail couples them (docs/model.md).

The camshaft (CamProfile) is the conventional baseline: a symmetric 3-4-5 polynomial lift
law (rise y = h (10 u^3 - 15 u^4 + 6 u^5) over half the duration, the mirror image back;
continuous acceleration, the standard law of cam design, e.g. Norton, Cam Design and
Manufacturing Handbook, 2009, ch. 3) with the hydraulic valve's stroke as its peak lift,
compared in two ways:

* equal terms (the `*_cam_*` columns): the lobe through the hydraulic valve's own threshold
  crossings at that speed, measured on its lift, so that both are open above the threshold
  over the same crank angles and only the lift's shape differs;
* each at its own timing (`*_cam_own_timing_*`): the cam at the fixed timing a camshaft has,
  by default the timing map's 3000 rpm angles at the threshold, while the hydraulic valve
  follows the map. A cam's lift is fixed in crank angle, so this one's time-area is
  (crank-angle area) / omega: it falls exactly as 1 / rpm (tested).

By default the valves run without a cylinder gas load (they open into port pressure, as in
the paper's figures). With gas_load ('wiebe', 'motored'; `hvts sweep --gas-load`) the
cylinder pressure (model.cylinder) acts on the valve's head at the crank angle, and the
trace's exhaust opening follows the exhaust valve: its blowdown starts at the valve's own
lift-off, a fixed point found by re-running the actuation with the trace's
exhaust_opening_deg at the last run's lift-off angle until it moves by under
BLOWDOWN_TOLERANCE_DEG (the load delays the lift-off, the lift-off moves the load; the trace
starts its blowdown at its 0.25 deg table point at or before that angle). The
intake valve's trace has its blowdown at the map's exhaust opening angle (the intake opens
against the 1-4 N left of it in the overlap). lift_profiles.png draws the hydraulic lift and
both lobes over crank angle at up to PROFILE_SPEEDS of the speeds.

Columns of sweep.csv (SI units; one row per speed or parameter value and valve type):
  rpm, valve, parameter, value,
  time_area_hydraulic_m_s, time_area_cam_m_s          integral of lift over time [m s]
  crank_angle_area_hydraulic_m_rad, crank_angle_area_cam_m_rad   over crank angle [m rad]
  opening_deg_hydraulic, closing_deg_hydraulic        where the lift crossed the timing threshold
  opening_deg_cam, closing_deg_cam                    the cam through those crossings (equal terms)
  peak_lift_hydraulic_m, peak_velocity_m_s, seating_velocity_m_s   (hydraulic valve)
  peak_acceleration_hydraulic_m_s2   the largest |dv/dt| of the actuation (in the cushions)
  peak_acceleration_hydraulic_outside_cushions_m_s2   away from both ends (driven by pressure)
  peak_acceleration_cam_m_s2     (equal terms) [m/s^2]
  time_area_cam_own_timing_m_s, crank_angle_area_cam_own_timing_m_rad, opening_deg_cam_own_timing,
  closing_deg_cam_own_timing, peak_acceleration_cam_own_timing_m_s2   the cam at its own timing
  supply_energy_j      hydraulic energy drawn per actuation [J]
  hydraulic_power_w    that energy times actuations per second (rpm / 120) [W per valve]
  energy_throttling_j, energy_friction_j, energy_cushion_j, energy_leakage_j   where it goes
                       (model.energy): throttling in the spool, friction, cushions, piston leakage
  energy_other_j       contacts, tank return, external work and stored energy
  energy_balance_j     supply energy minus the parts (the quadrature's residual)
  gas_load             none, wiebe or motored
  blowdown_start_deg   the trace's exhaust opening: the exhaust valve's lift-off [deg] (NaN:
                       no gas load, or an intake row)
  gas_force_at_liftoff_n   A_head (p_cyl - p_port) at the lift-off [N] (NaN: no gas load)
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .ecu import DEFAULT_MAP, ValveSchedule, map_weights
from .engine import CYCLE_DEG, MAX_RPM, rpm_to_rad_s
from .model.cylinder import CylinderParams, pressure_trace
from .model.energy import PARTS, energy_split
from .model.integrator import C_LIFT, C_T, C_VEL
from .model.offline_cache import offline_table
from .model.params import ParameterError, ValveParams
from .model.valve import Valve

RPM_MIN = 100.0  # [rpm] the slowest speed of a sweep (one actuation at constant speed; MAX_RPM the fastest)

KINDS = ('intake', 'exhaust')
COLUMNS = ('rpm', 'valve', 'parameter', 'value',
           'time_area_hydraulic_m_s', 'time_area_cam_m_s',
           'crank_angle_area_hydraulic_m_rad', 'crank_angle_area_cam_m_rad',
           'opening_deg_hydraulic', 'closing_deg_hydraulic', 'opening_deg_cam', 'closing_deg_cam',
           'peak_lift_hydraulic_m', 'peak_velocity_m_s', 'seating_velocity_m_s',
           'peak_acceleration_hydraulic_m_s2', 'peak_acceleration_hydraulic_outside_cushions_m_s2',
           'peak_acceleration_cam_m_s2',
           'time_area_cam_own_timing_m_s', 'crank_angle_area_cam_own_timing_m_rad',
           'opening_deg_cam_own_timing', 'closing_deg_cam_own_timing',
           'peak_acceleration_cam_own_timing_m_s2',
           'supply_energy_j', 'hydraulic_power_w',
           'energy_throttling_j', 'energy_friction_j', 'energy_cushion_j', 'energy_leakage_j',
           'energy_other_j', 'energy_balance_j', 'gas_load', 'blowdown_start_deg', 'gas_force_at_liftoff_n')
RISE_345_AT = 0.5  # the 3-4-5 rise ends at half the duration (symmetric profile)


def _345(u):
    """3-4-5 rise polynomial and its second derivative in u (0..1)."""
    return 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5, 60 * u - 180 * u ** 2 + 120 * u ** 3


@dataclass(frozen=True)
class CamProfile:
    """A camshaft lobe on the crank-angle scale: lift-off at start_deg, back on the seat
    duration_deg later, peak_lift at the middle (3-4-5 polynomial rise and return)."""
    start_deg: float     # [deg CA] lift-off
    duration_deg: float  # [deg CA] lift-off to seating
    peak_lift: float     # [m]

    def __post_init__(self):
        if not (math.isfinite(self.duration_deg) and 20.0 <= self.duration_deg <= 400.0):
            raise ParameterError('cam_duration_deg', self.duration_deg, '[20, 400] deg CA')
        if not (math.isfinite(self.peak_lift) and 1e-3 <= self.peak_lift <= 0.03):
            raise ParameterError('cam_peak_lift', self.peak_lift, '[0.001, 0.03] m')
        if not math.isfinite(self.start_deg):
            raise ParameterError('cam_start_deg', self.start_deg, 'a finite angle [deg CA]')

    def lift(self, theta_deg):
        """Lift [m] at crank angles theta_deg (array)."""
        u = (np.asarray(theta_deg, float) - self.start_deg) / self.duration_deg
        up = np.clip(u / RISE_345_AT, 0.0, 1.0)
        down = np.clip((1.0 - u) / (1.0 - RISE_345_AT), 0.0, 1.0)
        return self.peak_lift * np.where(u < RISE_345_AT, _345(up)[0], _345(down)[0])

    def peak_acceleration(self, omega: float) -> float:
        """Largest |d2y/dt2| [m/s^2] at crank speed omega [rad/s]: 5.77 h / T^2 of the 3-4-5 law,
        T the rise time."""
        u = np.linspace(0.0, 1.0, 20001)
        t_rise = math.radians(self.duration_deg * RISE_345_AT) / omega
        return float(self.peak_lift * np.abs(_345(u)[1]).max() / t_rise ** 2)

    @classmethod
    def through(cls, open_deg: float, close_deg: float, threshold: float, peak_lift: float):
        """The lobe whose lift crosses threshold [m] at open_deg and close_deg [deg CA]."""
        if not 0.0 < threshold < peak_lift:
            raise ParameterError('timing_lift_threshold', threshold, f'(0, cam peak lift {peak_lift} m)')
        # 3-4-5 rise reaches threshold / peak at u_t of the rise (bisection)
        lo, hi, r = 0.0, 1.0, threshold / peak_lift
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _345(mid)[0] < r else (lo, mid)
        u_t = 0.5 * (lo + hi) * RISE_345_AT  # fraction of the duration
        duration = (close_deg - open_deg) / (1.0 - 2.0 * u_t)
        return cls(open_deg - u_t * duration, duration, peak_lift)


def _map_angles(tmap: dict, kind: str, rpm: float) -> tuple[float, float]:
    w = map_weights(rpm, tmap['timing_map_rpm'])
    return tuple(sum(wt * tmap[f'{kind}_{e}_deg'][i] for i, wt in w) for e in ('open', 'close'))


def _crossings(theta, y, level):
    up = np.nonzero((y[:-1] < level) & (y[1:] >= level))[0]
    down = np.nonzero((y[:-1] >= level) & (y[1:] < level))[0]
    if not len(up) or not len(down):
        return math.nan, math.nan

    def at(i):
        return theta[i] + (level - y[i]) / (y[i + 1] - y[i]) * (theta[i + 1] - theta[i])
    return at(up[0]), at(down[-1])


GAS_LOADS = ('none', 'wiebe', 'motored')
BLOWDOWN_TOLERANCE_DEG = 0.01  # the fixed point of the blowdown start [deg]


def actuation(params: ValveParams, rpm: float, kind: str, tmap: dict | None = None,
              cam: CamProfile | None = None, gas_load: str = 'none') -> dict:
    """One actuation of a `kind` valve at constant rpm: the row of sweep.csv (see module).
    gas_load 'wiebe' or 'motored': the cylinder pressure (model.cylinder) on the valve's head;
    for the exhaust valve the trace's blowdown starts at the valve's own lift-off (iterated to
    BLOWDOWN_TOLERANCE_DEG), for the intake valve at the exhaust valve's map opening angle."""
    if kind not in KINDS:
        raise ParameterError('valve', kind, ' or '.join(KINDS))
    if gas_load not in GAS_LOADS:
        raise ParameterError('gas_load', gas_load, ' or '.join(GAS_LOADS))
    if not (math.isfinite(rpm) and RPM_MIN <= rpm <= MAX_RPM):
        raise ParameterError('rpm', rpm, f'[{RPM_MIN:g}, {MAX_RPM:g}] rpm')
    tmap = tmap or DEFAULT_MAP
    omega = rpm_to_rad_s(rpm)
    open_deg, close_deg = _map_angles(tmap, kind, rpm)
    if cam is None:
        o3, c3 = _map_angles(tmap, kind, 3000.0)
        cam = CamProfile.through(o3, c3, params.timing_lift_threshold, params.valve_stroke)
    sched = ValveSchedule(f'cyl1_{kind}1', 1, tmap, params)
    lead = 2e-3 + sched.d_open0  # time before the opening target at which the run starts [s]
    t_open = lead
    t_close = lead + math.radians(close_deg - open_deg) / omega
    exec_open = t_open - sched.d_open0
    sched.open_exec = exec_open
    exec_close = t_close - sched.close_delay(t_close)

    def run(cyl: CylinderParams | None):
        v = Valve(params)
        if cyl is not None:  # the cylinder's angle is the crank's (phase 0): open_deg at t_open
            v.set_cylinder_trace(pressure_trace(cyl))
            v.set_gas_load(cyl.head_area(kind), cyl.port_pressure(kind), 0.0)
            v.set_crank(0.0, math.radians(open_deg) - omega * t_open, omega, 0.0)
        v.command(exec_open, 'open')
        v.command(exec_close, 'close')
        return v.advance_to(t_close + 0.02)

    def angle(t_):
        return open_deg + math.degrees((t_ - t_open) * omega)

    blowdown, gas_force = math.nan, math.nan
    if gas_load == 'none':
        a = run(None)
    else:
        cyl = CylinderParams(combustion=gas_load)
        evo = _map_angles(tmap, 'exhaust', rpm)[0]
        for _ in range(8):
            cyl = cyl.replace(exhaust_opening_deg=evo)
            a = run(cyl)
            if kind == 'intake' or not a.events:
                break
            liftoff = angle(a.events[0]['t_liftoff'])
            done = abs(liftoff - evo) < BLOWDOWN_TOLERANCE_DEG
            evo = liftoff
            if done:
                break
        blowdown = cyl.exhaust_opening_deg
        if a.events:
            trace = pressure_trace(cyl)
            at = angle(a.events[0]['t_liftoff']) % CYCLE_DEG
            p_cyl = float(np.interp(at, np.arange(len(trace)) * CYCLE_DEG / len(trace), trace, period=CYCLE_DEG))
            gas_force = cyl.head_area(kind) * (p_cyl - cyl.port_pressure(kind))
    s = a.samples
    t, y, vel = s[:, C_T], s[:, C_LIFT], s[:, C_VEL]
    theta = open_deg + np.degrees((t - t_open) * omega)  # crank angle, constant speed
    yp = np.clip(y, 0.0, None)
    area_t = float(np.trapezoid(yp, t))
    acc = np.abs(np.gradient(vel, t))
    lc = params.cushion_length
    mid = (y > lc) & (y < params.valve_stroke - lc)
    ev = a.events[0] if a.events else {}
    o_h, c_h = _crossings(theta, y, params.timing_lift_threshold)
    # equal terms: the cam through the hydraulic valve's own crossings at this speed
    equal = (CamProfile.through(o_h, c_h, params.timing_lift_threshold, params.valve_stroke)
             if math.isfinite(o_h) and math.isfinite(c_h) and c_h > o_h else None)
    cams = {}
    for name, lobe in (('', equal), ('_own_timing', cam)):
        if lobe is None:
            cams[name] = dict(o=math.nan, c=math.nan, area=math.nan, acc=math.nan, th=None, y=None)
            continue
        th = np.linspace(lobe.start_deg, lobe.start_deg + lobe.duration_deg, 4001)
        yc = lobe.lift(th)
        o_c, c_c = _crossings(th, yc, params.timing_lift_threshold)
        cams[name] = dict(o=o_c, c=c_c, area=float(np.trapezoid(yc, np.radians(th))),
                          acc=lobe.peak_acceleration(omega), th=th, y=yc)
    energy = float(ev.get('supply_energy', math.nan))
    # the split over the actuation's own span, from the start to its seating (as supply_energy)
    split = energy_split(params, s[t <= ev.get('t_seat', t[-1])])
    other = sum(split[k] for k in PARTS if k not in ('throttling', 'friction', 'cushion', 'leakage'))
    ce, co = cams[''], cams['_own_timing']
    up = np.nonzero(y > 0.0)[0]
    lifted = slice(max(up[0] - 1, 0), up[-1] + 2) if len(up) else slice(0, 0)
    return dict(rpm=rpm, valve=kind, time_area_hydraulic_m_s=area_t, time_area_cam_m_s=ce['area'] / omega,
                crank_angle_area_hydraulic_m_rad=area_t * omega, crank_angle_area_cam_m_rad=ce['area'],
                opening_deg_hydraulic=o_h, closing_deg_hydraulic=c_h, opening_deg_cam=ce['o'],
                closing_deg_cam=ce['c'], peak_lift_hydraulic_m=float(y.max()),
                peak_velocity_m_s=float(np.abs(vel).max()),
                seating_velocity_m_s=float(ev.get('seating_velocity', math.nan)),
                peak_acceleration_hydraulic_m_s2=float(acc.max()),
                peak_acceleration_hydraulic_outside_cushions_m_s2=float(acc[mid].max()) if mid.any() else math.nan,
                peak_acceleration_cam_m_s2=ce['acc'],
                time_area_cam_own_timing_m_s=co['area'] / omega, crank_angle_area_cam_own_timing_m_rad=co['area'],
                opening_deg_cam_own_timing=co['o'], closing_deg_cam_own_timing=co['c'],
                peak_acceleration_cam_own_timing_m_s2=co['acc'],
                supply_energy_j=energy, hydraulic_power_w=energy * rpm / 120.0,
                energy_throttling_j=split['throttling'], energy_friction_j=split['friction'],
                energy_cushion_j=split['cushion'], energy_leakage_j=split['leakage'], energy_other_j=other,
                energy_balance_j=split['balance'], threshold_m=params.timing_lift_threshold,
                gas_load=gas_load, blowdown_start_deg=blowdown if kind == 'exhaust' else math.nan,
                gas_force_at_liftoff_n=gas_force,
                # lift profiles over crank angle (deg, m) for lift_profiles.png; not in sweep.csv
                profiles={'hydraulic': (theta[lifted], y[lifted]),
                          'cam': (ce['th'], ce['y']), 'cam_own_timing': (co['th'], co['y'])})


def seated_at_stroke_lift(params: ValveParams) -> float:
    """The lift [m] at which a valve has come to rest on its end stop: the stroke plus 90 % of the
    stop's static compression under the opening force (A_1 p_s against the closing side, the rod's
    ambient load, the safety spring at full lift). A valve that reaches the stroke still creeping
    through its cushion peaks short of it."""
    p = params
    f_open = (p.area_a * p.supply_pressure - p.area_b * p.tank_pressure - p.area_rod * p.ambient_pressure
              - p.safety_spring_preload - p.safety_spring_stiffness * p.valve_stroke - p.external_force)
    return p.valve_stroke + 0.9 * max(f_open, 0.0) / p.end_stop_stiffness


def _full_lift_short(params: ValveParams, rpm: float, tmap: dict):
    """(kind, peak lift [m]) of the first valve type whose map asks for full lift at rpm and whose
    feed-forward actuation (actuation) does not come to rest on its end stop (seated_at_stroke_lift)
    before its CLOSE acts; None."""
    full = seated_at_stroke_lift(params)
    for kind in KINDS:
        lift = sum(wt * tmap[f'{kind}_lift'][i] for i, wt in map_weights(rpm, tmap['timing_map_rpm']))
        if lift > 0.0:  # a partial lift: the HOLD, not the stroke, ends the rise
            continue
        peak = actuation(params, rpm, kind, tmap)['peak_lift_hydraulic_m']
        if peak < full:
            return kind, peak
    return None


@offline_table
def full_lift_speed_limit(params: ValveParams | None = None, tmap: dict | None = None, rpm: float = MAX_RPM,
                          resolution: float = 10.0):
    """None if every valve type that the timing map opens fully at `rpm` reaches its stroke between
    the OPEN and the CLOSE of the ECU's feed-forward there; else (the highest speed below rpm at
    which they all do, to `resolution` rpm (bisection; the shortfall grows with speed), the valve
    type and its peak lift at rpm). A valve still rising when its CLOSE acts closes with a delay that
    falls off steeply with the time it had, which the feed-forward's table follows only in part; so
    does one that reaches the stroke still creeping through its cushion (seated_at_stroke_lift).
    With the defaults the limit is 7740 rpm, where the ECU's closed loop without DDS (1 cylinder,
    8 cycles from cycle 2: core_engine.run_core, test_speed_limit) meets the timing to 0.002 deg;
    the limit is on the safe side (0.33 deg at 7840 rpm), and 8000 rpm misses 1 deg by 0.5 deg."""
    p = params or ValveParams()
    tmap = tmap or DEFAULT_MAP
    short = _full_lift_short(p, rpm, tmap)
    if short is None:
        return None
    ok, bad = RPM_MIN, float(rpm)
    while bad - ok > resolution:
        mid = 0.5 * (ok + bad)
        if _full_lift_short(p, mid, tmap) is None:
            ok = mid
        else:
            bad = mid
    return math.floor(ok / resolution) * resolution, short[0], short[1]


def parse_vary(text: str) -> tuple[str, np.ndarray]:
    """'name=lo:hi:n' -> (name, n values from lo to hi)."""
    try:
        name, spec = text.split('=', 1)
        lo, hi, n = spec.split(':')
        values = np.linspace(float(lo), float(hi), int(n))
    except ValueError:
        raise ParameterError('--vary', text, 'NAME=LO:HI:N (e.g. rod_diameter=0.003:0.008:6)') from None
    name = name.strip()
    if name not in ValveParams.spec():
        raise ParameterError('--vary', name, 'a ValveParams name', 'unknown parameter')
    if not 2 <= len(values) <= 200:
        raise ParameterError('--vary', text, 'N in [2, 200]')
    return name, values


def sweep(params: ValveParams, rpms=(1000, 2000, 3000, 4000, 5000, 6000, 7000), vary=None,
          tmap: dict | None = None, gas_load: str = 'none') -> list[dict]:
    """Rows over the speeds, or (vary = (name, values)) over one parameter at rpms[0]; gas_load
    as actuation's."""
    rows = []
    if vary is None:
        for rpm in rpms:
            for kind in KINDS:
                rows.append(dict(actuation(params, float(rpm), kind, tmap, gas_load=gas_load), parameter='',
                                 value=math.nan))
        return rows
    name, values = vary
    for x in values:
        p = ValveParams.from_mapping({name: float(x)}, base=params)
        for kind in KINDS:
            rows.append(dict(actuation(p, float(rpms[0]), kind, tmap, gas_load=gas_load), parameter=name,
                             value=float(x)))
    return rows


def write(rows: list[dict], out: Path) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / 'sweep.csv', 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in COLUMNS})
    return [out / 'sweep.csv'] + _plots(rows, out)


def _plots(rows, out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    paths = []
    figs = [('sweep.png', sweep_figure(rows))]
    if not rows[0]['parameter']:
        figs.append(('lift_profiles.png', lift_profiles_figure(rows)))
    for name, fig in figs:
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        paths.append(out / name)
    return paths


PROFILE_SPEEDS = 4  # lift_profiles.png: at most this many speeds, spread over the sweep's


def lift_profiles_figure(rows):
    """The figure of lift_profiles.png: per speed (at most PROFILE_SPEEDS, the lowest, the
    highest and evenly between), the hydraulic valve's lift over crank angle, the cam through
    the same 0.5 mm crossings (equal terms) and the cam at its own fixed timing, for both valve
    types; the timing threshold dotted."""
    import matplotlib.pyplot as plt
    rpms = sorted({r['rpm'] for r in rows})
    if len(rpms) > PROFILE_SPEEDS:
        rpms = [rpms[int(round(i))] for i in np.linspace(0, len(rpms) - 1, PROFILE_SPEEDS)]
    fig, axes = plt.subplots(len(rpms), 1, figsize=(12, 2.9 * len(rpms) + 0.8), sharex=True,
                             layout='constrained', squeeze=False)
    axes = axes[:, 0]
    for ax, rpm in zip(axes, rpms):
        for r in (x for x in rows if x['rpm'] == rpm):
            kind = r['valve']
            colour = KIND_STYLE[kind]['color']
            for key, style, what in (('hydraulic', dict(lw=2.0), 'hydraulic'),
                                     ('cam', dict(lw=1.3, ls='--'), 'cam through the same crossings'),
                                     ('cam_own_timing', dict(lw=1.0, ls=':'),
                                      'cam at its own timing (the 3000 rpm map)')):
                th, y = r['profiles'][key]
                if th is not None:
                    ax.plot(th, np.asarray(y) * 1e3, color=colour, label=f'{kind}, {what}', **style)
        thr = rows[0].get('threshold_m', 0.5e-3)
        ax.axhline(thr * 1e3, color='k', lw=0.8, ls=':')
        ax.set_title(f'{rpm:.0f} rpm')
        ax.set_ylabel('lift [mm]')
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel('crank angle [deg], 0 = intake TDC')
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc='outside lower center', ncol=3, fontsize=9)
    fig.suptitle('valve lift over crank angle: hydraulic valve and camshaft (3-4-5 lobe)')
    return fig


# intake drawn wide and pale under the thinner exhaust: where the two coincide both stay visible
KIND_STYLE = {'intake': dict(color='tab:blue', lw=3.2, alpha=0.5, ms=7),
              'exhaust': dict(color='tab:red', lw=1.3, alpha=1.0, ms=4)}


def sweep_figure(rows):
    """The figure of sweep.png: time-area, peak acceleration, time-area ratio, hydraulic power
    and seating velocity over engine speed (or over the one varied parameter, its unit on the
    axis and the speed in the title); the legend below the panels."""
    import matplotlib.pyplot as plt
    varied = rows[0]['parameter']
    if varied:
        unit = ValveParams.spec()[varied]['unit']
        xkey, xlabel = 'value', f'{varied} [{unit}]'
        title = f'hydraulic valve against a camshaft at {rows[0]["rpm"]:.0f} rpm, over {varied}'
    else:
        xkey, xlabel = 'rpm', 'engine speed [rpm]'
        title = 'hydraulic valve against a camshaft over engine speed'
    fig, axes = plt.subplots(1, 5, figsize=(23, 5), layout='constrained')
    for kind in KINDS:
        st = KIND_STYLE[kind]
        rs = [r for r in rows if r['valve'] == kind]
        x = [r[xkey] for r in rs]
        axes[0].plot(x, [r['time_area_hydraulic_m_s'] * 1e6 for r in rs], 'o-', label=f'{kind}, hydraulic', **st)
        axes[0].plot(x, [r['time_area_cam_m_s'] * 1e6 for r in rs], 's--',
                     label=f'{kind}, cam, equal crossings', **st)
        axes[0].plot(x, [r['time_area_cam_own_timing_m_s'] * 1e6 for r in rs], 'd:',
                     label=f'{kind}, cam at its own timing', **st)
        axes[1].plot(x, [r['peak_acceleration_hydraulic_m_s2'] for r in rs], 'o-', label=f'{kind}, hydraulic', **st)
        axes[1].plot(x, [r['peak_acceleration_hydraulic_outside_cushions_m_s2'] for r in rs], 'o:',
                     label=f'{kind}, hydraulic outside the cushions', **st)
        axes[1].plot(x, [r['peak_acceleration_cam_m_s2'] for r in rs], 's--',
                     label=f'{kind}, cam, equal crossings', **st)
        axes[1].plot(x, [r['peak_acceleration_cam_own_timing_m_s2'] for r in rs], 'd:',
                     label=f'{kind}, cam at its own timing', **st)
        axes[2].plot(x, [r['time_area_hydraulic_m_s'] / r['time_area_cam_m_s'] for r in rs], 's--',
                     label=f'{kind}, cam, equal crossings', **st)
        axes[2].plot(x, [r['time_area_hydraulic_m_s'] / r['time_area_cam_own_timing_m_s'] for r in rs], 'd:',
                     label=f'{kind}, cam at its own timing', **st)
        axes[3].plot(x, [r['hydraulic_power_w'] for r in rs], 'o-', label=f'{kind}, hydraulic', **st)
        axes[4].plot(x, [r['seating_velocity_m_s'] for r in rs], 'o-', label=f'{kind}, hydraulic', **st)
    axes[0].set_ylabel('time-area [mm s]')
    axes[1].set_ylabel('peak valve acceleration [m/s^2]')
    axes[1].set_yscale('log')
    axes[2].set_ylabel('time-area hydraulic / cam [1]')
    axes[2].axhline(1.0, color='k', lw=0.8)
    axes[3].set_ylabel('hydraulic power per valve [W]')
    axes[4].set_ylabel('seating velocity [m/s]')
    for ax, name in zip(axes, ('time-area per actuation', 'peak acceleration', 'time-area, hydraulic over cam',
                               'hydraulic power', 'seating velocity')):
        ax.set_xlabel(xlabel)
        ax.set_title(name)
        ax.grid(alpha=0.3)
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc='outside lower center', ncol=4, fontsize=9)
    fig.suptitle(title)
    return fig
