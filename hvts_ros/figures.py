"""`hvts figures --out DIR`: the paper's Fig. 9-14 reproduced with the model, and their numbers.

Every curve is one offline `simulate()` run with the paper's command profile
(OPEN at 1 ms, CLOSE after the switching time), from the same valve parameters
(defaults, or --params/--set). The sweeps follow paper section 4:

* Fig. 9  valve (piston rod) lift at the paper's operating point: p_s 15 MPa, D 10 mm,
  switching 3.5 ms;
* Fig. 10 pressure in a) chamber A and b) chamber B (supply pressure added);
* Fig. 11 spool displacement at switching times 2.5 ... 4.5 ms;
* Fig. 12 the lift at those switching times;
* Fig. 13 lift at piston diameters 6 ... 14 mm (rod 0.6 D, cushions sized with the piston:
  sized_piston), p_s 15 MPa, 3.5 ms,
  against a gas load of FIG13_GAS_LOAD = 250 N (5 bar on a 25 mm valve head), and
  the same sweep without a load (fig13b): the paper's point, that a too-small piston
  does not reach full lift, needs a load to push against (6 mm then peaks at 6.8 mm;
  with no load it reaches 8 mm, since its small area needs little oil). Large pistons
  fall short in both cases for the opposite reason: the motion is flow-limited, as
  the spool's ports pass a fixed flow and a larger area needs more of it for the same
  velocity (14 mm peaks near 6 mm);
* Fig. 14 lift at supply pressures 10 ... 20 MPa, D 10 mm, 3.5 ms.

For each figure: figNN_<name>.png (with the OPEN and CLOSE command times marked),
figNN_<name>.csv (time [s] and one column per curve, every 10th RK4 step), and
figures.json with each curve's summary (max lift, opening and closing times, seating
velocity, time-area, ...).
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from .analysis import json_safe
from .model.integrator import C_LIFT, C_PA, C_PB, C_PS, C_SPOOL, C_T
from .model.params import ValveParams
from .model.simulate import simulate, summary

SWITCHING_TIMES = (2.5e-3, 3.0e-3, 3.5e-3, 4.0e-3, 4.5e-3)
PISTON_DIAMETERS = (6e-3, 8e-3, 10e-3, 12e-3, 14e-3)
SUPPLY_PRESSURES = (10e6, 12.5e6, 15e6, 17.5e6, 20e6)
FIG13_GAS_LOAD = 250.0  # [N]
DURATION = 0.012  # [s]
OPEN_AT = 1e-3  # [s]
EVERY = 10  # CSV rows: every 10th step


def sized_piston(params: ValveParams, d: float) -> ValveParams:
    """params with a piston of diameter d [m] (Fig. 13): the rod 0.6 d, and the cushions' areas
    (cushion_entry_area, cushion_bleed_area) scaled with the piston area, so that each piston's
    cushion passes the same oil velocity A_1 v per area: a cushion is sized with its piston."""
    k = (d / params.piston_diameter) ** 2
    return replace(params, piston_diameter=d, rod_diameter=0.6 * d,
                   cushion_entry_area=params.cushion_entry_area * k,
                   cushion_bleed_area=params.cushion_bleed_area * k)


def _runs(params: ValveParams):
    """figure key -> (title, y column, unit scale, y label, [(label, Run, switching time [s])])"""
    st0 = 3.5e-3
    sims = {}
    point = (f'p_s {params.supply_pressure / 1e6:g} MPa, D {params.piston_diameter * 1e3:g} mm, '
             f'switching {st0 * 1e3:g} ms')
    sims['fig09_lift'] = (f'Fig. 9 valve lift ({point})', C_LIFT, 1e3, 'lift [mm]',
                          [('lift', simulate(params, DURATION, OPEN_AT, st0), st0)])
    run = sims['fig09_lift'][4][0][1]
    sims['fig10_pressures'] = (f'Fig. 10 chamber pressures ({point})', None, 1e-6, 'pressure [MPa]',
                               [('p_a', run, st0), ('p_b', run, st0), ('p_supply', run, st0)])
    sw = [(f'{st * 1e3:.1f} ms', simulate(params, DURATION, OPEN_AT, st), st) for st in SWITCHING_TIMES]
    sims['fig11_spool_switching_time'] = ('Fig. 11 spool displacement at several switching times',
                                          C_SPOOL, 1e3, 'spool position [mm]', sw)
    sims['fig12_lift_switching_time'] = ('Fig. 12 valve lift at several switching times', C_LIFT, 1e3,
                                         'lift [mm]', sw)
    for key, load, what in (('fig13_lift_piston_diameter', FIG13_GAS_LOAD,
                             f'gas load {FIG13_GAS_LOAD:.0f} N'),
                            ('fig13b_lift_piston_diameter_no_load', 0.0, 'no gas load')):
        sims[key] = (
            f'Fig. 13 valve lift at several piston diameters (rod 0.6 D, {what})',
            C_LIFT, 1e3, 'lift [mm]',
            [(f'D {d * 1e3:.0f} mm', simulate(replace(sized_piston(params, d), external_force=load),
                                              DURATION, OPEN_AT, st0), st0)
             for d in PISTON_DIAMETERS])
    sims['fig14_lift_supply_pressure'] = (
        f'Fig. 14 valve lift at several supply pressures (D {params.piston_diameter * 1e3:g} mm, '
        f'switching {st0 * 1e3:g} ms)', C_LIFT, 1e3, 'lift [mm]',
        [(f'{ps / 1e6:g} MPa', simulate(replace(params, supply_pressure=ps), DURATION, OPEN_AT, st0), st0)
         for ps in SUPPLY_PRESSURES])
    return sims


def _command_markers(ax, curves, colours=None):
    """Dotted lines at the OPEN command and at each curve's CLOSE command (OPEN + switching
    time), in the curve's colour when the switching times differ."""
    ax.axvline(OPEN_AT * 1e3, color='k', ls=':', lw=1.2, label='OPEN command')
    closes = sorted({st for _, _, st in curves})
    for i, st in enumerate(closes):
        colour = colours[i] if colours and len(closes) > 1 else '0.45'
        ax.axvline((OPEN_AT + st) * 1e3, color=colour, ls='-.', lw=1.2,
                   label='CLOSE command' if len(closes) == 1 else f'CLOSE command, {st * 1e3:.1f} ms')


def make_figures(out, params: ValveParams | None = None) -> dict:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params = (params or ValveParams()).validate()
    cols = {'p_a': C_PA, 'p_b': C_PB, 'p_supply': C_PS}
    numbers = {'open_at_s': OPEN_AT, 'duration_s': DURATION, 'dt_s': params.dt, 'figures': {}}
    for key, (title, col, scale, ylabel, curves) in _runs(params).items():
        t = curves[0][1].samples[::EVERY, C_T]
        table = {'t': t}
        if key == 'fig10_pressures':
            fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True, layout='constrained')
            s = curves[0][1].samples
            for ax, name, label in ((axes[0], 'p_a', 'a) chamber A'), (axes[1], 'p_b', 'b) chamber B')):
                ax.plot(s[:, C_T] * 1e3, s[:, cols[name]] * scale, label=label)
                ax.plot(s[:, C_T] * 1e3, s[:, C_PS] * scale, '--', color='tab:green', label='supply p_s')
                _command_markers(ax, curves)
                ax.set_ylabel(ylabel)
                ax.legend(loc='center left', bbox_to_anchor=(1.01, 0.5), fontsize=9)
                ax.grid(alpha=0.3)
            axes[0].set_title(title)
            axes[1].set_xlabel('time [ms]')
            for name, c in cols.items():
                table[name] = curves[0][1].samples[::EVERY, c]
        else:
            fig, ax = plt.subplots(figsize=(10, 5), layout='constrained')
            colours = []
            for label, run, _ in curves:
                line, = ax.plot(run.samples[:, C_T] * 1e3, run.samples[:, col] * scale, label=label)
                colours.append(line.get_color())
                table[label] = run.samples[::EVERY, col]
            _command_markers(ax, curves, colours)
            ax.set_title(title)
            ax.set_xlabel('time [ms]')
            ax.set_ylabel(ylabel)
            ax.legend(loc='center left', bbox_to_anchor=(1.01, 0.5), fontsize=9)
            ax.grid(alpha=0.3)
        fig.savefig(out / f'{key}.png', dpi=110)
        plt.close(fig)
        names = list(table)
        np.savetxt(out / f'{key}.csv', np.column_stack([table[n] for n in names]), delimiter=',',
                   header=','.join(names), comments='', fmt='%.9g')
        numbers['figures'][key] = {
            'title': title, 'png': f'{key}.png', 'csv': f'{key}.csv',
            'curves': {label: summary(run) for label, run, _ in curves} if key != 'fig10_pressures' else
            {'peak_p_a_pa': float(curves[0][1].samples[:, C_PA].max()),
             'peak_p_b_pa': float(curves[0][1].samples[:, C_PB].max()),
             'min_p_supply_pa': float(curves[0][1].samples[:, C_PS].min())}}
    (out / 'figures.json').write_text(json.dumps(json_safe(numbers), indent=2))
    return numbers
