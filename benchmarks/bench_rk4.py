"""RK4 throughput (one valve, batched on all cores), solve_ivp comparison, dt stability limit.

Run: make benchmarks   (or .venv/bin/python benchmarks/bench_rk4.py)
Prints figures only; nothing here is asserted.
"""
import os
import time

import numpy as np
from scipy.integrate import solve_ivp

from hvts_ros.model.equations import N_INTEGRATED, N_STATE, S_CMD, pack, rest_state, rhs
from hvts_ros.model.integrator import C_LIFT
from hvts_ros.model.params import ValveParams, stable_dt_limit
from hvts_ros.model.simulate import simulate
from hvts_ros.model.valve import Valve, ValveBank


def cycle_valve(p, duration):
    v = Valve(p)
    period = 0.02
    for k in range(int(duration / period) + 1):
        v.command(k * period + 1e-3, 'open')
        v.command(k * period + 4.5e-3, 'close')
    return v


def main():
    p = ValveParams()
    cycle_valve(p, 0.05).advance_to(0.05)  # compile / load cache
    v = cycle_valve(p, 2.0)
    t0 = time.perf_counter()
    a = v.advance_to(2.0)
    el = time.perf_counter() - t0
    single = a.rk4_steps / el
    print(f'one valve: {single / 1e6:.2f} M RK4 steps/s on one core (dt = {p.dt * 1e6:g} us, '
          f'{2.0 / el:.1f} x real time)')
    n = 16
    ValveBank([p] * n).advance_steps(1000)  # compile / load cache
    bank = ValveBank([p] * n)
    for i in range(n):
        bank.command(i, 1e-3 + i * 1e-3, 'open')
        bank.command(i, 4.5e-3 + i * 1e-3, 'close')
    steps = int(1.0 / p.dt)
    t0 = time.perf_counter()
    bank.advance_steps(steps)
    el = time.perf_counter() - t0
    print(f'batched, {n} valves on {os.cpu_count()} cores: {n * steps / el / 1e6:.2f} M steps/s total '
          f'({n * steps / el / 1e6 / os.cpu_count():.2f} M per core)')

    # solve_ivp (Radau, same right-hand side via rhs.py_func) at matched accuracy
    duration = 0.0105
    ref = simulate(ValveParams(dt=0.25e-6), duration=duration).samples
    pv = pack(p)
    s = rest_state(p)
    ds = np.empty(N_STATE)
    q = np.empty(8)

    def f(t, y):
        s[:N_INTEGRATED] = y
        rhs.py_func(s, pv, 0.0, ds, q)
        return ds[:N_INTEGRATED].copy()
    scale = np.array([1, 1e-3, 1, 1e-3, 1, 1e7, 1e7, 1e7, 10.0])
    t0 = time.perf_counter()
    y = s[:N_INTEGRATED].copy()
    lift_err = 0.0
    for (a_, b_), u in zip(((0, 1e-3), (1e-3, 4.5e-3), (4.5e-3, duration)), (-1.0, 1.0, -1.0)):
        s[S_CMD] = u
        te = ref[(ref[:, 0] > a_) & (ref[:, 0] <= b_), 0][::100]
        sol = solve_ivp(f, (a_, b_), y, method='Radau', rtol=1e-7, atol=1e-9 * scale, t_eval=te,
                        dense_output=True)
        lift_err = max(lift_err, np.abs(sol.y[3] - np.interp(te, ref[:, 0], ref[:, C_LIFT])).max())
        y = sol.sol(b_)
    el_ivp = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(20):
        simulate(p, duration=duration)
    el_rk = (time.perf_counter() - t0) / 20
    print(f'solve_ivp Radau (rtol 1e-7, lift error {lift_err * 1e6:.2f} um): {el_ivp * 1e3:.0f} ms; '
          f'compiled RK4 dt = {p.dt * 1e6:g} us: {el_rk * 1e3:.1f} ms -> {el_ivp / el_rk:.0f} x faster')

    # stability limit: largest dt whose actuation stays bounded
    print(f'validate() limit (estimate, margin): {stable_dt_limit(p) * 1e6:.1f} us')
    last_ok = None
    for dt in np.arange(10e-6, 200e-6, 5e-6):
        vv = Valve(p.replace(dt=float(dt)), validate=False)
        vv.command(1e-3, 'open')
        vv.command(4.5e-3, 'close')
        r = vv.advance_to(0.02, raise_on_error=False)
        ok = r.status == 0 and r.events and abs(r.events[0]['peak_lift'] - 8.02e-3) < 0.2e-3
        if not ok:
            print(f'measured stability limit: stable up to {last_ok * 1e6:.0f} us, '
                  f'diverges or wrong at {dt * 1e6:.0f} us')
            break
        last_ok = dt


if __name__ == '__main__':
    main()
