"""Offline simulation of one valve with the paper's command profile, and its summary.

Profile (paper section 4): OPEN at ``open_at``, CLOSE after ``switching_time``
(the distributor's "re-steering" time, 3.5 ms in the paper).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .integrator import C_LIFT, C_T, C_VEL
from .params import ParameterError, ValveParams
from .valve import Valve


@dataclass
class Run:
    params: ValveParams
    open_at: float
    switching_time: float
    samples: np.ndarray  # (n, 8), SAMPLE_COLUMNS, every step (t = k dt)
    events: list


def simulate(params: ValveParams | None = None, duration: float = 0.02, open_at: float = 1e-3,
             switching_time: float = 3.5e-3, decimation: int = 1) -> Run:
    params = (params or ValveParams()).validate()
    for name, value, lo in (('duration', duration, 0.0), ('open_at', open_at, 0.0),
                            ('switching_time', switching_time, 0.0)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= lo) \
                or (name != 'open_at' and value == 0):
            raise ParameterError(name, value, f'{"[" if name == "open_at" else "("}{lo:g}, inf) s')
    if duration > 10.0:
        raise ParameterError('duration', duration, '(0, 10] s')
    v = Valve(params, decimation=decimation)
    v.command(open_at, 'open')
    v.command(open_at + switching_time, 'close')
    a = v.advance_to(duration)
    return Run(params, open_at, switching_time, a.samples, a.events)


def _crossing_up(t, y, level, start=0):
    idx = np.nonzero((y[start:-1] < level) & (y[start + 1:] >= level))[0]
    if not len(idx):
        return math.nan
    i = idx[0] + start
    return t[i] + (level - y[i]) / (y[i + 1] - y[i]) * (t[i + 1] - t[i])


def summary(run: Run) -> dict:
    """Headline figures of one actuation (SI units; NaN -> None for JSON).

    Durations are `*_duration_s` and `*_delay_s`, never `*_time_s` (which in events.csv is a sim time):
    opening_duration_s: OPEN command to 90 % of the full valve stroke (None if never reached);
    closing_duration_s: CLOSE command to seat contact; opening_delay_s, closing_delay_s: OPEN
    (CLOSE) command to the timing threshold crossed; time_area_m_s: integral of lift dt.
    """
    p = run.params
    t = run.samples[:, C_T]
    y = run.samples[:, C_LIFT]
    v = run.samples[:, C_VEL]
    close_at = run.open_at + run.switching_time
    ev = run.events[0] if run.events else None
    t90 = _crossing_up(t, y, 0.9 * p.valve_stroke)
    yp = np.clip(y, 0.0, None)
    out = {
        'max_lift_m': float(y.max()) if len(y) else math.nan,
        'opening_duration_s': t90 - run.open_at,
        'closing_duration_s': (ev['t_seat'] - close_at) if ev else math.nan,
        'seating_velocity_m_s': ev['seating_velocity'] if ev else math.nan,
        'peak_velocity_m_s': float(np.abs(v).max()) if len(v) else math.nan,
        'time_area_m_s': float(np.sum(0.5 * (yp[1:] + yp[:-1]) * np.diff(t))),
        'opening_delay_s': (ev['t_open'] - run.open_at) if ev else math.nan,
        'closing_delay_s': (ev['t_close'] - close_at) if ev else math.nan,
        'supply_energy_j': ev['supply_energy'] if ev else math.nan,
        # falls of a chamber pressure below cavitation_pressure in the actuation (integrator)
        'cavitation_count': int(ev['cavitation_count']) if ev else None,
        'reached_full_lift': bool(not math.isnan(t90) and t90 <= close_at),
        'dt_s': p.dt,
    }
    return {k: (None if isinstance(val, float) and math.isnan(val) else val) for k, val in out.items()}
