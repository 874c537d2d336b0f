"""Kill one plant process mid-run, start it again, report what happened (one JSON line).

    .venv/bin/python scripts/restart_scenario.py BAG DOMAIN_ID

Known problem (why this is not in the test suite yet): in about one run in three the
restarted plant joins the clock, has heard the ECU's commands before joining, and then
applies none (commands_applied stays 0), so `intake_events_after_restart` is empty.
"""
import json
import sys

from hvts_ros.harness import EngineGraph


def main(bag, domain):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, processes=True, domain_id=domain,
                     record=bag, crank_params={'lockstep_timeout': 1.0}) as g:
        g.run_cycles(2, timeout=180)
        g.kill_plant('cyl1_intake1')
        c_kill = g.cycles()
        g.run_cycles(3, timeout=180)  # lockstep goes on without the dead plant (after 1 s)
        t_restart = g.sim_time()
        g.restart_plant('cyl1_intake1')
        g.wait_for(lambda: g.obs.status['cyl1_intake1'].sim_time > t_restart, timeout=120)  # joined
        c_restart = g.cycles()
        g.run_cycles(3, timeout=180)
        after = [dict(cycle=e.cycle, peak_lift=e.peak_lift) for e in g.obs.events
                 if e.valve_id == 'cyl1_intake1' and e.cycle >= c_restart]
        dead = [e for e in g.obs.events if e.valve_id == 'cyl1_exhaust1' and c_kill <= e.cycle < c_restart]
        g.wait_for(lambda: (g.diagnostic('hvts/plant/cyl1_intake1') or (0, 0, {}))[2].get('sim_time', '0')
                   > '0.0', timeout=10)
        st = g.obs.status['cyl1_intake1']
        diag = (g.diagnostic('hvts/plant/cyl1_intake1') or (0, '', {}))[2]
    print(json.dumps(dict(c_kill=c_kill, c_restart=c_restart, intake_events_after_restart=after,
                          exhaust_events_while_dead=len(dead), restarted_status=dict(
                              sim_time=st.sim_time, commands_applied=st.commands_applied,
                              rejected=st.rejected_commands, missed=st.missed_deadlines),
                          restarted_diagnostics=diag)))


if __name__ == '__main__':
    main(sys.argv[1], int(sys.argv[2]))
