"""Where the engine kernel's time goes: the parts of its coupled grid step timed apart.

Run: .venv/bin/python benchmarks/bench_kernel_parts.py [--rpm 3000] [--steps 20000] [--repeats 4]

The 16-valve engine on one rail of bench_engine_kernel.py runs for 0.3 s of engine time; the
bank's state at the first kernel call past 0.2 s is kept, and from it compiled loops of
--steps grid steps (dt 10 us, no commands) time, CPU seconds per simulated second, best of
--repeats:

  rk4        integrator._rk4_all alone: the valves' RK4 over the bank, each line at a fixed
             supply pressure (the physics of the valves, as the C reference of
             ../shared/reference steps it)
  + rail     integrator._rk4_rail: the same with the rail's state in the step (rail_rhs at
             each stage, the lines fed at the rail's stage pressure)
  + copies   and the copy of the step's start and the held-out columns (_copy_rail_state,
             _hold_out)
  + checks   and the per-valve checks of the step (_grid_checks: switching functions,
             guard bounds, stall test)
  kernel     integrator.advance_rail itself over the same steps without commands: the
             above and the per-valve bookkeeping (monitors, samples at every 10th step, the
             valves stepped alone where a step crossed a contact onset as they settle)

and, last, the whole engine case of bench_engine_kernel.py (commands, onsets located, the
members' Python), best of --repeats. The differences between the rows are the parts' costs.
Nothing is asserted; CPU times on a shared host move by 10-20 % (run it on an idle machine).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # this checkout's hvts_ros, not the installed one
sys.path.insert(0, str(HERE))

import numpy as np
from numba import njit

import bench_engine_kernel
import hvts_ros.model.integrator as integrator
import hvts_ros.model.valve as valve
from hvts_ros.model.equations import GS_TC
from hvts_ros.model.integrator import (_copy_rail_state, _grid_checks, _hold_out, _rk4_all, _rk4_rail, _switches,
                                       rail_work)


@njit(cache=False)
def _parts(level, S, n, R, RP, P, FE, GL, TAB, CR, steps, dt):
    """steps grid steps from S, R: level 0 _rk4_all, 1 _rk4_rail, 2 with the copies, 3 with the
    checks (on the work arrays of _advance_rail: integrator.rail_work)."""
    K1, K2, K3, K4, T, Q, S0, X0, G0, G1, RK, RT, R0, PU, PUL, FO, A, ic, FL, GS = rail_work()
    LD = (FE, GL, TAB, CR, FO, GS)
    GS[GS_TC, 0] = np.nan
    for j in range(n):
        A[j] = 1.0
        PU[j] = R[0]
        _switches(S, j, P, G0)
    Sf, Pf = S.reshape(S.size), P.reshape(P.size)
    K1f, K2f, K3f, K4f = K1.reshape(K1.size), K2.reshape(K2.size), K3.reshape(K3.size), K4.reshape(K4.size)
    Tf, Qf, S0f = T.reshape(T.size), Q.reshape(Q.size), S0.reshape(S0.size)
    G0f, G1f = G0.reshape(G0.size), G1.reshape(G1.size)
    for k in range(steps):
        t = k * dt
        if level == 0:
            _rk4_all(Sf, n, t, dt, Pf, LD, PU, K1f, K2f, K3f, K4f, Tf, Qf)
            continue
        if level >= 2:
            _copy_rail_state(S0, R0, S, R, n)
        _rk4_rail(Sf, n, R, RP, t, dt, Pf, LD, PU, A, K1f, K2f, K3f, K4f, Tf, Qf, RK, RT)
        if level >= 2:
            _hold_out(S, S0, R, R0, n, A)
        if level >= 3:
            _grid_checks(Sf, S0f, Pf, K1f, G0f, G1f, A, n, dt, FL)
    return S[0, 0]


def captured_bank(rpm: float):
    """The engine case's bank, rail and call at its first kernel call past 0.2 s, with copies
    of the state then."""
    kept = {}
    advance = valve.advance_rail

    def spy(bank, rail, call):
        if not kept and call.k0 * call.dt > 0.2:
            kept['at'] = (bank, rail, call, bank.S.copy(), rail.R.copy(), bank.mons.copy())
        return advance(bank, rail, call)
    valve.advance_rail = spy
    try:
        bench_engine_kernel.case(rpm, True, False, 0.3)
    finally:
        valve.advance_rail = advance
    return kept['at']


def main():
    ap = argparse.ArgumentParser(description=' '.join(__doc__.split('\n\n')[0].split()))
    ap.add_argument('--rpm', type=float, default=3000.0, help='engine speed [rpm] (default: 3000)')
    ap.add_argument('--steps', type=int, default=20000, help='grid steps per timed loop (default: 20000)')
    ap.add_argument('--repeats', type=int, default=4, help='repeats, the best kept (default: 4)')
    args = ap.parse_args()
    bank, rail, call, S, R, mons = captured_bank(args.rpm)
    n, dt, steps = call.n, call.dt, args.steps
    sim = steps * dt
    rows = []
    for level, name in enumerate(('rk4', '+ rail', '+ copies', '+ checks')):
        best = np.inf
        for _ in range(args.repeats + 1):  # (the first compiles)
            S1, R1 = S.copy(), R.copy()
            t0 = time.process_time()
            _parts(level, S1, n, R1, rail.RP, bank.P, bank.FE, bank.GL, bank.TAB, bank.CR, steps, dt)
            best = min(best, time.process_time() - t0)
        rows.append((name, best / sim))
    best = np.inf
    for _ in range(args.repeats):
        S1, R1, m1 = S.copy(), R.copy(), mons.copy()
        res = np.zeros_like(bank.results)
        samples = np.zeros((n, steps // 10 + 2, call.samples.shape[2]))
        events = np.zeros((n, 64, call.events.shape[2]))
        rail_samples = np.zeros((steps // 10 + 2, rail.samples.shape[1]))
        t0 = time.process_time()
        integrator._advance_rail(S1, n, R1, rail.RP, 0, steps, dt, bank.P, bank.FE, bank.GL, bank.TAB, bank.CR,
                                 call.cmd_t, call.cmd_u, np.zeros_like(call.n_cmd), 10, samples, m1, events, res,
                                 rail_samples)
        best = min(best, time.process_time() - t0)
    rows.append(('kernel, no commands', best / sim))
    rows.append(('engine case', min(bench_engine_kernel.case(args.rpm, True, False, 0.4)
                                    for _ in range(args.repeats))))
    print(f'16 valves on one rail, {args.rpm:.0f} rpm, dt {dt * 1e6:.0f} us; CPU s per simulated s, best of '
          f'{args.repeats}')
    print(f'  {"part":<22s} {"cumulative":>10s} {"the part":>9s}')
    before = 0.0
    for name, v in rows:
        print(f'  {name:<22s} {v:10.4f} {v - before:9.4f}')
        before = v


if __name__ == '__main__':
    main()
