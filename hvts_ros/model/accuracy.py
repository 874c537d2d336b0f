"""The accuracy of RK4 at a valve's dt: the estimate that ValveParams.validate() holds against
the accuracy it asks of dt (ACCURACY_*, the specification of the default dt in
docs/performance.md).

``accuracy_estimate(params)`` steps the valve alone, through the integrator's entry point, on
the paper's command profile at dt and at dt/2 and returns the Richardson estimate of the error
at dt. It reads the parameters as the kernel does (equations.pack, equations.rest_state), so the
model's modules import in one order: equations and the integrator below, this module, then
params.py, whose validate() imports it when it first runs (so that reading parameters loads no
numba kernel).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import TYPE_CHECKING

import numpy as np

from .equations import N_CM, N_GAS, N_PARAMS, N_STATE, NB, U_CLOSE, U_OPEN, pack, pad_trace, rest_state
from .integrator import (C_LIFT, C_PA, C_PB, N_EVENT_FIELDS, N_MONITOR, N_RESULT, N_SAMPLE_COLS, R_SAMPLES,
                         R_STATUS, Bank, Call, advance_bank, new_monitor)
from .offline_cache import offline_table

if TYPE_CHECKING:
    from .params import ValveParams

# the accuracy that validate() asks of dt
ACCURACY_LIFT = 1e-6         # [m]
ACCURACY_PRESSURE = 1e-3     # [1] of the supply pressure
ACCURACY_MARGIN = 0.9        # the estimate must be within 90 % of them (it is within 10 % of the truth)

T_END = 0.014        # [s] end of the profile: the valve has seated
T_HOLD_OPEN = 3.5e-3  # [s] from OPEN to CLOSE: the paper's 3.5 ms re-steering time


def _profile(params: 'ValveParams', t_open: float) -> tuple[int, np.ndarray]:
    """(status, samples (rows, SAMPLE_COLUMNS)) of the valve alone at rest on its seat from t = 0,
    OPEN at t_open and CLOSE T_HOLD_OPEN later, every grid point up to T_END."""
    dt = params.dt
    S = np.zeros((N_STATE, NB))
    S[:, 0] = rest_state(params)
    P = np.zeros((N_PARAMS, NB))
    P[:, 0] = pack(params)
    FE = np.zeros(NB)
    FE[0] = params.external_force
    mons = new_monitor(S[:, 0]).reshape(1, N_MONITOR)
    results = np.zeros((1, N_RESULT), np.int64)
    n = int(math.floor(T_END / dt + 1e-9))
    samples = np.empty((1, n, N_SAMPLE_COLS))
    advance_bank(Bank(S=S, P=P, FE=FE, GL=np.zeros((N_GAS, NB)), TAB=pad_trace(np.zeros(4)), CR=np.zeros(N_CM),
                      mons=mons, results=results),
                 Call(n=1, k0=0, n_steps=n, dt=dt, cmd_t=np.array([[t_open, t_open + T_HOLD_OPEN]]),
                      cmd_u=np.array([[U_OPEN, U_CLOSE]]), n_cmd=np.array([2], np.int64), decim=1,
                      samples=samples, events=np.empty((1, 8 + int(n * dt / 1e-3), N_EVENT_FIELDS))))
    return int(results[0, R_STATUS]), samples[0, :results[0, R_SAMPLES]]


@functools.lru_cache(maxsize=256)
@offline_table
def accuracy_estimate(params: 'ValveParams') -> tuple[float, float]:
    """(lift error [m], worst chamber pressure error [fraction of p_s]) of RK4 at params.dt,
    estimated by step doubling (Richardson: 16/15 of the difference to a dt/2 run, RK4 being
    fourth order) on the paper's profile (OPEN off the grid, CLOSE 3.5 ms later, until the
    valve has seated); (inf, inf) if either run's guard trips. Cached per parameter set."""
    t_open = 1e-3 + 0.37 * params.dt
    runs = [_profile(dataclasses.replace(params, dt=dt), t_open) for dt in (params.dt, 0.5 * params.dt)]
    if any(status != 0 for status, _ in runs):
        return math.inf, math.inf
    a, b = runs[0][1], runs[1][1][1::2]
    n = min(len(a), len(b))
    d = np.abs(a[:n] - b[:n]) * (16.0 / 15.0)
    return float(d[:, C_LIFT].max()), float(max(d[:, C_PA].max(), d[:, C_PB].max()) / params.supply_pressure)
