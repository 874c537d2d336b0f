"""Reliability with real nodes: bad input, faults and restarts that only a graph shows.

Bad inputs tried here: BAD_YAML (node start-up, 24: in-process through each node's main(),
3 of them also as a process), BAD_CLI (hvts arguments, 7), run-time set_parameters values
over the parameter services, and bad solenoid commands on the wire. Faults: crank
signal loss, a dead ECU (the plants' driver watchdog, a restarted ECU taking over), a
lockstep crank waiting on a dead plant, the ECU's watchdog on a steady clock while sim
time stops, a plant process killed (SIGKILL) and restarted mid-run. What the cores decide
(monitors, validation, ordering, safe state) is tested without DDS in test_ecu_core.py
and test_plant_core.py.
"""
import math
import subprocess
import sys

import numpy as np
import pytest
from hvts_msgs.msg import SolenoidCommand, SolenoidCommandArray

from hvts_ros.harness import EngineGraph
from hvts_ros.model.equations import S_Y
from hvts_ros.model.params import ValveParams
from hvts_ros.plant import SETTINGS
from hvts_ros.nodes.common import RELIABLE

NAN, INF = math.nan, math.inf

# (node, YAML body under ros__parameters, words the one-line error must contain)
BAD_YAML = [
    ('plant_node', 'piston_diameter: -0.01', ["'piston_diameter'", '-0.01', '(0.001, 0.1] m']),
    ('plant_node', 'piston_diameter: "ten"', ["'piston_diameter'", "'ten'", 'a number in (0.001, 0.1] m']),
    ('plant_node', 'rod_diameter: 0.012', ["'rod_diameter'", '0.012', 'piston_diameter']),
    ('plant_node', 'dt: 5.0e-5', ["'dt'", '5e-05', 'stab']),
    ('plant_node', 'supply_pressure: .nan', ["'supply_pressure'", 'nan']),
    ('plant_node', 'valve_stroke: .inf', ["'valve_stroke'", 'inf']),
    ('plant_node', 'fault: explode', ["'fault'", 'explode', 'supply_loss']),
    ('plant_node', 'valve_id: cylX_piston', ['valve_id', 'cylX_piston', 'cyl<N>_intake<M>']),
    ('ecu_node', 'intake_close_deg: [5.0, 5.0, 5.0, 5.0]', ["'intake_close_deg[0]'", '5.0', '(10.0, 720]']),
    ('ecu_node', 'timing_map_rpm: [3000.0, 1000.0, 5000.0, 7000.0]', ["'timing_map_rpm'", 'increasing']),
    ('ecu_node', 'exhaust_open_deg: [490.0]', ["'exhaust_open_deg'", '4 angles']),
    ('ecu_node', 'exhaust_close_deg: [710.0, 710.0, 730.0, 900.0]', ["'exhaust_close_deg[2]'", '730.0', '720']),
    ('crank_node', 'engine_speed_rpm: 12000.0', ["'engine_speed_rpm'", '12000.0', '9000.0']),
    ('crank_node', 'mode: turbo', ["'mode'", 'turbo', 'lockstep']),
    ('crank_node', 'tick_period: 0.0', ["'tick_period'", '0.0', '1e-05']),
    ('plant_node', 'piston_diameter: [1,', ['params file']),  # not YAML at all
    ('plant_container', 'valve_ids: [cyl1_intake1, cyl1_intake1]', ["'valve_ids'", 'distinct']),
    ('plant_container', 'valve_ids: [cyl1_intake1, cyl1_piston]', ['valve_id', 'cyl1_piston', 'cyl<N>_intake<M>']),
    ('ecu_node', 'intake_lift: [0.0005, 0.004, 0.004, 0.004]', ["'intake_lift[0]'", '0.0005', '0.0015']),
    ('ecu_node', 'timing_map_rpm: []', ["'timing_map_rpm'"]),
    ('plant_container', 'valve_ids: []', ["'valve_ids'"]),
    ('plant_node', "valve_id: 'cyl1_intake1 '", ["'valve_id'", "'cyl1_intake1 '", 'nothing before or after']),
    ('plant_node', 'valve_id: cyl1_intake9', ["'valve_id'", "'cyl1_intake9'", 'M in 1..2']),
    ('ecu_node', 'lead_time: 0.5', ["'lead_time'", '0.5', '0.1']),
]


def _words(err, node, words):
    assert 'Traceback' not in err, err
    line = [ln for ln in err.splitlines() if f'{node}: error:' in ln]
    assert line, err
    for w in words:
        assert w in line[0], (w, line[0])


@pytest.fixture
def node_main(monkeypatch, domain_id, capsys):
    """Run a node's main() in this process; returns (exit code, stderr)."""
    import importlib
    import signal
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def run(node, args):
        try:
            code = importlib.import_module(f'hvts_ros.nodes.{node}').main([node, *args])
        finally:
            for sig, handler in saved.items():
                signal.signal(sig, handler)
        return code, capsys.readouterr().err
    return run


@pytest.mark.graph
@pytest.mark.parametrize('node,body,words', BAD_YAML, ids=[f'{n}:{b[:24]}' for n, b, _ in BAD_YAML])
def test_bad_yaml_exits_2_with_one_line_naming_the_parameter(tmp_path, node, body, words, node_main):
    f = tmp_path / 'bad.yaml'
    f.write_text(f'{node}:\n  ros__parameters:\n    {body}\n')
    code, err = node_main(node, ['--ros-args', '--params-file', str(f)])
    assert code == 2, err
    _words(err, node, words)


SMOKE = [BAD_YAML[0], BAD_YAML[8], BAD_YAML[15]]


@pytest.mark.graph
@pytest.mark.parametrize('node,body,words', SMOKE, ids=[f'{n}:{b[:24]}' for n, b, _ in SMOKE])
def test_bad_yaml_in_a_node_process_exits_2_with_one_line(tmp_path, node, body, words, domain_id):
    f = tmp_path / 'bad.yaml'
    f.write_text(f'{node}:\n  ros__parameters:\n    {body}\n')
    import os
    p = subprocess.run([sys.executable, '-m', f'hvts_ros.nodes.{node}', '--ros-args', '--params-file', str(f)],
                       capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)))
    assert p.returncode == 2, p.stderr
    _words(p.stderr, node, words)


@pytest.mark.graph
def test_an_error_in_a_callback_is_not_reported_as_a_configuration_error(domain_id, monkeypatch):
    """run_node maps start-up configuration errors to exit 2; a ValueError raised later (in
    a callback: a bug) comes out with its traceback."""
    from hvts_ros.nodes import common
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))

    class Boom:
        def __init__(self):
            self.calls = 0

        def __call__(self):
            import rclpy
            node = rclpy.create_node('boom')
            node.create_timer(0.01, self._fail)
            return node

        def _fail(self):
            raise ValueError('a bug in a callback')
    import signal
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with pytest.raises(ValueError, match='a bug in a callback'):
            common.run_node(Boom(), ['boom'])
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


BAD_CLI = [
    (['bench', '--rpm', '-5'], "'--rpm'"),
    (['bench', '--cycles', '0'], "'--cycles'"),
    (['bench', '--cylinders', 'nan'], "'--cylinders'"),
    (['simulate', '--set', 'piston_diameter=nan'], "'piston_diameter'"),
    (['simulate', '--set', 'rod_diameter=0.02'], "'rod_diameter'"),
    (['simulate', '--set', 'no_such_parameter=1'], "'no_such_parameter'"),
    (['simulate', '--dt', '1e-3'], "'--dt'"),
]


@pytest.mark.unit
@pytest.mark.parametrize('argv,word', BAD_CLI, ids=[' '.join(a) for a, _ in BAD_CLI])
def test_bad_cli_arguments_exit_2(argv, word):
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', *argv], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and word in p.stderr and 'Traceback' not in p.stderr, p.stderr


def test_what_the_executor_had_queued_for_a_destroyed_ecu_comes_to_nothing(ros_context):
    """A plant status, a crank state or a timer event that the executor had taken before the ECU
    node was destroyed still reaches its callback: it does nothing (the readers, publishers and
    timers it would use are gone) instead of ending the spin with InvalidHandle, as a plant
    status announcing events not yet read did (its retry timer reset)."""
    from hvts_msgs.msg import CrankState, PlantStatus
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from hvts_ros.nodes.ecu_node import EcuNode
    ecu = EcuNode(context=ros_context, parameter_overrides=[Parameter('cylinders', value=1),
                                                           Parameter('valves_per_cylinder', value=2)])
    on_status = [s.callback for s in ecu.subscriptions if s.msg_type is PlantStatus][0]
    on_crank = [s.callback for s in ecu.subscriptions if s.msg_type is CrankState][0]
    timers = [t.callback for t in ecu.timers]
    assert ecu.crank_params['mode'] == 'lockstep' and len(timers) >= 3
    status = serialize_message(PlantStatus(valve_id=['cyl1_intake1'], events_published=[3]))
    crank = CrankState(angle=0.1, speed=314.0, speed_setpoint=314.0, crank_signal=True)
    crank.header.stamp.nanosec = 5_000_000
    ecu.destroy_node()
    on_status(status)
    on_crank(serialize_message(crank))
    for callback in timers:
        callback()
    assert ecu.core.last_clock == -math.inf  # (the crank state was not acted on)


def test_what_the_executor_had_queued_for_a_destroyed_crank_comes_to_nothing(ros_context):
    """The crank node's pacing and diagnostics timers and its subscriptions, called after
    destroy_node (events the executor had queued): nothing happens, no InvalidHandle."""
    from hvts_ros.nodes.crank_node import CrankNode
    crank = CrankNode(context=ros_context)
    subs, timers = list(crank.subscriptions), [t.callback for t in crank.timers]
    k = crank.core.k
    assert len(timers) >= 2 and subs
    crank.destroy_node()
    for callback in timers:
        callback()
    for sub in subs:
        sub.callback(sub.msg_type())
    assert crank.core.k == k  # (no tick went out)


def _destroy(g, node):
    """A node of the graph stopped and destroyed, as a process that dies: its timers cancelled and
    the executor spun past any timer event of theirs already queued (one taken after the node's
    destruction would meet its destroyed publishers: rclpy raises InvalidHandle out of the spin),
    then removed from the executor and destroyed."""
    for t in node.timers:
        t.cancel()
    for _ in range(5):
        g.executor.spin_once(timeout_sec=0.01)
    g.executor.remove_node(node)
    g.nodes.remove(node)
    node.destroy_node()


def _node(g, vid):
    return next(p for p in g.plants if p.valve_id == vid)


def _plant(g, vid):
    return _node(g, vid).plant


@pytest.mark.graph
def test_bad_runtime_parameters_are_rejected_and_change_nothing(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id) as g:
        g.run_cycles(1, timeout=120)
        node, plant = _node(g, 'cyl1_intake1'), _plant(g, 'cyl1_intake1')
        before = (plant.params, plant.fault_mode)
        bad_plant = [dict(piston_diameter=NAN), dict(piston_diameter=INF), dict(rod_diameter=0.02),
                     dict(supply_pressure=-1.0), dict(fault='explode'), dict(sample_decimation=3),
                     dict(valve_stroke=0.0), dict(timing_lift_threshold=0.02)]
        for values in bad_plant:
            (r,) = g.set_params(node, **values)
            assert not r.successful and list(values)[0] in r.reason, (values, r.reason)
        assert (plant.params, plant.fault_mode) == before
        ecu_map = dict(g.ecu.map)
        bad_ecu = [dict(intake_close_deg=[5.0, 5.0, 5.0, 5.0]), dict(timing_map_rpm=[1.0, 1.0, 2.0, 3.0]),
                   dict(exhaust_open_deg=[NAN, 490.0, 480.0, 470.0]), dict(supply_pressure_min=-1.0),
                   dict(cylinders=2), dict(intake_lift=[0.5e-3] * 4), dict(intake_lift=[0.01] * 4),
                   dict(lead_time=0.001)]
        for values in bad_ecu:
            (r,) = g.set_params(g.ecu, **values)
            assert not r.successful and list(values)[0].split('[')[0] in r.reason, (values, r.reason)
        assert g.ecu.map == ecu_map
        rpm = g.crank.rpm
        for values in (dict(engine_speed_rpm=NAN), dict(engine_speed_rpm=-5.0), dict(mode='turbo'),
                       dict(tick_period=0.001), dict(real_time_factor=0.0)):
            (r,) = g.set_params(g.crank, **values)
            assert not r.successful and list(values)[0] in r.reason, (values, r.reason)
        assert g.crank.rpm == rpm
        c0 = g.cycles()
        g.run_cycles(1, timeout=120)  # still running
        assert g.cycles() > c0


@pytest.mark.graph
def test_bytes_that_are_no_message_on_every_topic_the_nodes_read_are_refused_and_the_engine_runs_on(domain_id):
    """Raw bytes that are not the CDR of the topic's type (empty, a bare encapsulation header, a
    header and junk), published on every topic the crank, the ECU, the plants and the observer
    read: each reader refuses them (a raw reader counts and logs them, rclpy's typed take drops
    them), no callback raises, and every valve actuates in the cycles after."""
    from hvts_msgs.msg import CrankState, EcuProgress, PlantStatus, RailState, ValveEventArray
    junk = (b'', b'\x00\x01', b'\x00\x01\x00\x00' + b'\xff' * 7, b'\x00\x01\x00\x00' + bytes(range(256)) * 3)
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rail='process', domain_id=domain_id) as g:
        g.run_cycles(2, timeout=120)
        topics = [(CrankState, '/crank_state'), (SolenoidCommandArray, '/cyl1/solenoid_commands'),
                  (ValveEventArray, '/valve_events'), (RailState, f'/{next(iter(g.rails))}/state'), (PlantStatus, '/plant_status'),
                  (EcuProgress, '/ecu_progress')]
        pubs = [g.observer.create_publisher(cls, topic, RELIABLE) for cls, topic in topics]
        g.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs), timeout=30)
        for p in pubs:
            for b in junk:
                p.publish(b)
        c0 = g.cycles()
        g.run_cycles(4, timeout=120)
        later = [e for e in g.obs.events if e.cycle == c0 + 2]  # (a whole cycle after the junk)
    assert sorted(e.valve_id for e in later) == sorted(g.ids) and all(e.peak_lift > 7.5e-3 for e in later)
    assert all(abs(e.opening_angle - e.target_opening_angle) < 0.0175 for e in later)  # 1 deg CA


@pytest.mark.graph
def test_bad_commands_are_rejected_counted_and_reported(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id) as g:
        g.run_cycles(2, timeout=120)
        pub = g.observer.create_publisher(SolenoidCommandArray, '/cyl1/solenoid_commands', RELIABLE)
        g.wait_for(lambda: pub.get_subscription_count() >= 1, timeout=30)  # the plants' (no history reader in process)
        t = g.sim_time()
        O = SolenoidCommand.OPEN
        ep = g.ecu.core.epoch
        bad = [('cyl1_intake1', O, NAN, 1000, ep), ('cyl1_intake1', O, INF, 1000, ep),
               ('cyl1_intake1', O, -INF, 1000, ep), ('cyl2_intake1', O, t + 1e-3, 1000, ep),
               ('bogus', O, t + 1e-3, 1000, ep), ('cyl1_intake1', 7, t + 1e-3, 1000, ep),
               ('cyl1_intake1', O, t + 1e-3, 0, ep), ('cyl1_intake1', O, t + 1e6, 1000, ep),
               ('cyl1_intake1', O, t + 1e-3, 2**64 - 1, ep), ('cyl1_intake1', O, t + 1e-3, 1000, 1)]
        msgs = [[SolenoidCommand(valve_id=vid, command=cmd, execution_time=et, sequence=seq, ecu_epoch=epoch)]
                for vid, cmd, et, seq, epoch in bad]
        msgs[-3:] = [msgs[-3] + msgs[-2] + msgs[-1]]  # (several to one message as well)
        msgs.insert(0, [])  # and none: an empty array changes nothing
        for commands in msgs:
            pub.publish(SolenoidCommandArray(commands=commands))
        expected = {'nonfinite_time': 3, 'unknown_valve': 2, 'unknown_command': 1, 'out_of_order': 1,
                    'too_far_ahead': 1, 'sequence_jump': 1, 'stale_sender': 1}
        intake, exhaust = _plant(g, 'cyl1_intake1'), _plant(g, 'cyl1_exhaust1')
        g.wait_for(lambda: intake.rejected == 10, timeout=30)
        assert {k: v for k, v in intake.rejected_by.items() if v} == expected
        # the cylinder's other plant heard them all: those of a valve outside the cylinder it refuses
        # too, those of its sibling are not its own (neither counted nor refused)
        assert {k: v for k, v in exhaust.rejected_by.items() if v} == {'unknown_valve': 2}
        c_bad = g.cycles()
        g.run_cycles(2, timeout=120)
        g.wait_for(lambda: (g.diagnostic('hvts/plant/cyl1_intake1') or (0,))[0] == 1
                   and g.diagnostic('hvts/plant/cyl1_intake1')[2]['rejected_commands'] == '10', timeout=30)
        lvl, msg, kv = g.diagnostic('hvts/plant/cyl1_intake1')
        assert 'rejected' in msg and kv['rejected_nonfinite_time'] == '3' and kv['rejected_too_far_ahead'] == '1'
        assert g.obs.status['cyl1_intake1'].rejected_commands == 10
        # the plant kept running: actuations after the bad commands, on time
        later = [e for e in g.obs.events if e.valve_id == 'cyl1_intake1' and e.cycle > c_bad]
        assert later and all(e.peak_lift > 7.5e-3 for e in later)
        # a command whose time has passed is applied at once and counted as a missed deadline (from
        # a stream of its own, a later epoch: under the ECU's next number it raced the ECU's command)
        missed = intake.missed
        pub.publish(SolenoidCommandArray(commands=[SolenoidCommand(
            valve_id='cyl1_intake1', command=SolenoidCommand.CLOSE, execution_time=0.0, sequence=1, ecu_epoch=ep + 1)]))
        g.wait_for(lambda: intake.missed == missed + 1, timeout=30)


def _ecu_diag(g):
    g.wait_for(lambda: g.diagnostic('hvts/ecu') is not None and g.ecu.faults
               and all(k in g.diagnostic('hvts/ecu')[1] for k in g.ecu.faults), timeout=30)
    return g.diagnostic('hvts/ecu')


@pytest.mark.graph
def test_crank_signal_loss_closes_every_valve_and_recovers(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id) as g:
        g.run_cycles(2, timeout=120)
        # lose the crank while the intake valve is open (60-130 deg into the intake stroke)
        g.wait_for(lambda: 60 < math.degrees(g.obs.crank.angle) < 130, timeout=60)  # 36 deg per tick
        (r,) = g.set_params(g.crank, crank_signal=False)
        assert r.successful
        g.wait_for(lambda: 'crank_signal_lost' in g.ecu.faults, timeout=30)
        assert _ecu_diag(g)[0] == 2
        t_lost = g.crank.t
        g.wait_for(lambda: g.crank.t > t_lost + 0.01, timeout=120)  # the CLOSE commands are applied
        applied = {p.valve_id: p.plant.commands_applied for p in g.plants}
        g.wait_for(lambda: g.crank.t > t_lost + 0.06, timeout=120)  # 50 ms more, no crank state
        for p in g.plants:
            assert p.plant.valve.state[S_Y] < 1e-4, p.valve_id  # every valve back on its seat
            assert p.plant.commands_applied == applied[p.valve_id]  # nothing scheduled meanwhile
        (r,) = g.set_params(g.crank, crank_signal=True)
        g.wait_for(lambda: 'crank_signal_lost' not in g.ecu.faults, timeout=30)
        n, c = len(g.obs.events), g.crank.cycle
        g.wait_for(lambda: g.crank.cycle >= c + 3, timeout=120)
        assert len(g.obs.events) >= n + 4  # scheduling resumed: both valves, two cycles


@pytest.mark.graph
@pytest.mark.slow
def test_killed_plant_restarts_rejoins_within_one_cycle_and_the_bag_stays_readable(domain_id, tmp_path):
    """SIGKILL one plant mid-run (lockstep, recorded), start it again: the engine runs on
    without it, the new process joins the running clock and makes its next actuation
    within one engine cycle, on time and with no missed deadline; the bag holds both
    processes' samples, each run contiguous."""
    from hvts_ros.analysis import read_bag, summarize, event_rows
    bag = tmp_path / 'bag'
    vid, other = 'cyl1_intake1', 'cyl1_exhaust1'
    with EngineGraph(cylinders=1, valves_per_cylinder=2, processes=True, domain_id=domain_id,
                     record=bag, crank_params={'lockstep_timeout': 1.0}) as g:
        g.run_cycles(2, timeout=180)
        g.kill_plant(vid)
        c_kill = g.cycles()
        g.run_cycles(3, timeout=180)  # the lockstep goes on without the dead plant
        t_restart = g.sim_time()
        g.restart_plant(vid)
        g.wait_for(lambda: g.obs.status[vid].sim_time > t_restart, timeout=120)
        t_join = g.obs.status[vid].sim_time
        g.run_cycles(3, timeout=180)
        period = 4 * math.pi / g.obs.crank.speed  # one engine cycle [s]
        st = g.obs.status[vid]
        after = [e for e in g.obs.events if e.valve_id == vid and e.opening_time > t_join]
        # the two whole cycles run while it was dead (the one of the kill is cut; how many more
        # pass before the join depends on how fast the new process starts)
        while_dead = [e for e in g.obs.events if e.valve_id == other and c_kill < e.cycle < c_kill + 3]
    assert len(while_dead) >= 2, [e.cycle for e in while_dead]  # the rest of the engine ran on
    assert len(after) >= 2, [e.opening_time for e in after]
    assert after[0].open_command_time - t_join < period  # resumed within one engine cycle
    assert st.missed_deadlines == 0 and st.rejected_commands == 0
    for e in after:
        assert e.peak_lift > 0.95 * e.target_lift
        assert abs(math.degrees(e.opening_angle - e.target_opening_angle)) < 1.0
        assert abs(math.degrees(e.closing_angle - e.target_closing_angle)) < 1.0
    rec = read_bag(bag)                             # readable across the kill
    summary = summarize(rec, event_rows(rec))
    assert summary['plant_restarts'] == 1 and summary['batch_gaps'] == 0, summary
    t = rec.samples[vid]['time']
    jumps = t[1:][(t[1:] - t[:-1]) > 1.5e-4]
    # one hole, the dead span. The new run starts on the clock's tick grid one tick (5 ms) before
    # its first status (test_join_of_a_running_clock_waits_for_the_streams_and_starts_one_tick_back);
    # here: by whole ticks before the first status the observer heard, one when it heard the first
    # (more when the observer's reader matched the new process's status writer after its first
    # statuses: the join waits for the readers of its samples and events, not of its statuses)
    assert len(jumps) == 1, (jumps, t_join)
    back = (t_join - (jumps[0] - (t[1] - t[0]))) / 0.005
    assert back > 1 - 1e-6 and abs(back - round(back)) < 0.02, (jumps, t_join, back)
    assert max(abs(e['opening_time'] - a.opening_time) for e, a in zip(
        [e for e in rec.events if e['valve_id'] == vid and e['opening_time'] > t_join], after)) == 0.0


def _stopped_between_batches(domain_id, **hosting):
    """An engine of node processes, batches every 15 ms of sim time, a crank that stops after one
    cycle, between two batch times (asserted), closed by SIGINT: (the graph, the last clock time
    [s], the samples each plant should have published by then)."""
    g = EngineGraph(rpm=3000, processes=True, domain_id=domain_id, plant_params={'publish_period': 0.015},
                    crank_params={'stop_after_cycles': 1}, **hosting)
    try:
        g.run_cycles(1, timeout=120)
        g.spin_for(0.5)
        t_end = g.sim_time()
    finally:
        g.close()
    assert abs(t_end / 0.015 - round(t_end / 0.015)) > 0.1, t_end  # the stop is between batch times
    return g, t_end, int(round(t_end / (ValveParams().dt * 10)))  # (sample_decimation 10)


@pytest.mark.graph
@pytest.mark.slow
def test_plant_processes_flush_their_last_partial_batch_on_sigint(domain_id):
    """One process per node: on SIGINT each plant publishes the samples it still holds before its
    context goes down, so the observer has every sample up to the last clock time (rclpy's
    own SIGINT handler shut the context down first, and the last batch was lost)."""
    g, t_end, n = _stopped_between_batches(domain_id, cylinders=1, valves_per_cylinder=2)
    for vid in ('cyl1_intake1', 'cyl1_exhaust1'):
        assert g.obs.samples[vid] == n, (vid, g.obs.samples[vid], t_end)


@pytest.mark.graph
@pytest.mark.slow
def test_a_plant_container_flushes_every_plant_and_exits_on_sigint_by_itself(domain_id):
    """Eight plants in one plant_container: on SIGINT every plant publishes its last samples and
    status, and the process waits once for all of them to be acknowledged, then exits 0. (It
    waited up to 1 s per publisher and plant, three publishers a plant, for acknowledgements that
    come at the writers' heartbeat, and was SIGKILLed 10 s after the SIGINT.)"""
    g, t_end, n = _stopped_between_batches(domain_id, cylinders=2, valves_per_cylinder=4, plants_per_process=8)
    (container,) = [p for p in g.procs if p.hvts_exe == 'plant_container']
    assert g.killed_at_stop == [] and container.returncode == 0, (g.killed_at_stop, container.returncode)
    assert len(g.ids) == 8 and all(g.obs.samples[v] == n for v in g.ids), (dict(g.obs.samples), t_end)


@pytest.mark.graph
def test_ecu_watchdog_runs_on_a_steady_clock_while_sim_time_stops(ros_context, spin_nodes):
    """use_sim_time true and no /clock: the ECU's crank watchdog still fires (a timer on ROS
    time would wait for the clock it watches)."""
    import rclpy
    from hvts_msgs.msg import CrankState
    from rclpy.parameter import Parameter

    from hvts_ros.nodes.ecu_node import EcuNode
    ecu = EcuNode(context=ros_context, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('crank_timeout_wall', value=0.3),
        Parameter('cylinders', value=1), Parameter('valves_per_cylinder', value=2)])
    feeder = rclpy.create_node('feeder', context=ros_context)
    pub = feeder.create_publisher(CrankState, '/crank_state', RELIABLE)
    spin = spin_nodes(ecu, feeder)
    spin(30.0, until=lambda: pub.get_subscription_count() >= 1, period=0.01)
    pub.publish(CrankState(angle=0.1, speed=314.0, speed_setpoint=314.0, crank_signal=True))
    spin(10.0, until=lambda: 'crank_signal_lost' in ecu.faults, period=0.01)
    assert 'crank_signal_lost' in ecu.faults and 'wall time' in ecu.faults['crank_signal_lost']['crank']


@pytest.mark.graph
def test_a_lockstep_crank_waiting_on_a_dead_plant_is_no_crank_loss_for_the_ecu(domain_id):
    """A plant stops answering in lockstep: the crank waits its lockstep_timeout of wall time
    before it leaves the plant out; the ECU, which hears no new crank state meanwhile, must not
    call that a crank loss (it commanded every valve CLOSE and closed a healthy exhaust 104 deg
    early). The ECU's own crank_timeout_wall is set below the crank's wait, so that only what
    the ECU learns from the crank (its lockstep_timeout, the repeated state of a waiting tick)
    keeps it from a crank loss. (The in-process plants share one PlantStatus a tick, which waits
    for the dead one: the healthy exhaust is left out, and taken back, at every tick, a wait of
    lockstep_timeout each.)"""
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id,
                     crank_params={'lockstep_timeout': 0.5}, ecu_params={'crank_timeout_wall': 0.3}) as g:
        g.run_cycles(2, timeout=120)
        g.wait_for(lambda: g.ecu.core.crank_wait == g.crank.lockstep_timeout, timeout=30)  # read from the crank
        dead = _node(g, 'cyl1_intake1')
        g.executor.remove_node(dead)
        try:
            c = g.cycles()
            g.run_cycles(3, timeout=120)
            later = [e for e in g.obs.events if e.valve_id == 'cyl1_exhaust1' and e.cycle > c]
        finally:
            g.executor.add_node(dead)
        assert 'crank_signal_lost' not in g.ecu.core.fault_counts, g.ecu.faults
        assert later and all(abs(math.degrees(e.closing_angle - e.target_closing_angle)) < 1.0 for e in later)


@pytest.mark.graph
def test_a_dead_ecu_leaves_no_valve_open_and_a_restarted_ecu_takes_over(domain_id):
    """The ECU dies between a valve's OPEN and its CLOSE: the plant's driver watchdog closes
    the valve driver_watchdog after the OPEN and reports ERROR. A new ECU (a later epoch,
    sequence from 1 again) takes the valves over: actuations resume, no command refused."""
    from rclpy.parameter import Parameter

    from hvts_ros.nodes.ecu_node import EcuNode
    from hvts_ros.plant import SETTINGS
    from hvts_ros.schema import Command
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id,
                     crank_params={'lockstep_ecu': False}) as g:
        g.run_cycles(2, timeout=120)
        plant = _plant(g, 'cyl1_intake1')
        g.wait_for(lambda: plant.driver[1] == Command.OPEN, timeout=60)  # OPEN heard, CLOSE not yet
        old = g.ecu
        _destroy(g, old)
        t_open = plant.driver[0]
        g.wait_for(lambda: g.sim_time() > t_open + SETTINGS['driver_watchdog'].default + 0.05, timeout=120)
        assert plant.watchdog_closes == 1 and plant.valve.state[S_Y] < 1e-4
        g.wait_for(lambda: (g.diagnostic('hvts/plant/cyl1_intake1') or (0,))[0] == 2, timeout=30)
        assert 'driver watchdog' in g.diagnostic('hvts/plant/cyl1_intake1')[1]
        n = len(g.obs.events)
        g.ecu = EcuNode(context=g.ctx, parameter_overrides=[Parameter('cylinders', value=1),
                                                             Parameter('valves_per_cylinder', value=2)])
        g._add(g.ecu)
        g.wait_for(lambda: len([e for e in g.obs.events[n:] if e.valve_id == 'cyl1_intake1']) >= 2, timeout=120)
        assert plant.epoch == g.ecu.core.epoch and plant.takeovers == 1
        assert plant.rejected == 0 and plant.health()[0] != 2


@pytest.mark.graph
def test_an_ecu_process_killed_in_real_time_is_replaced_and_takes_over(domain_id):
    """Real time, node processes, the ECU a command line of its own (an hvts ecu_node with the
    graph's start gate): SIGKILL it and start the same command again (kill_ecu, restart_ecu). The
    new ECU (a later epoch) commands both valves, and each actuates in every one of 5 cycles after
    its first event (benchmarks/bench_ecu_restart.py measures the takeover: about 1.3-2.3 s)."""
    # (the gate: cyl1's command topic read by its one plant_container, no recorder)
    cmd = [sys.executable, '-m', 'hvts_ros.nodes.ecu_node', '--ros-args', '-p', 'cylinders:=1',
           '-p', 'valves_per_cylinder:=2', '-p', 'start_gate_subscribers:=[1]']
    with EngineGraph(cylinders=1, valves_per_cylinder=2, mode='realtime', processes=True, plants_per_process=2,
                     ecu=cmd, domain_id=domain_id) as g:
        assert g.ecu_start_gate == [1]
        g.run_cycles(5, timeout=120)
        first = g.ecu_process()
        g.kill_ecu()
        assert first.returncode == -9
        with pytest.raises(KeyError):
            g.ecu_process()
        epoch0 = max(e.ecu_epoch for e in g.obs.events)
        second = g.restart_ecu()
        assert second is g.ecu_process() and second.args == cmd
        with pytest.raises(ValueError, match='still runs'):
            g.restart_ecu()
        g.wait_for(lambda: any(e.ecu_epoch > epoch0 for e in g.obs.events[-8:]), timeout=60,
                   what='an event answering the new ECU')
        start = g.cycles() + 1
        want = set(range(start, start + 5))

        def missing():  # (each valve's cycles of the five with no event of the new ECU yet; the plants
            # may lag the crank on a loaded machine: the events are waited for, not the crank)
            got = {vid: set() for vid in g.ids}
            for e in g.obs.events:
                if e.ecu_epoch > epoch0 and e.cycle in want:
                    got[e.valve_id].add(e.cycle)
            return {vid: sorted(want - c) for vid, c in got.items() if want - c}
        g.wait_for(lambda: not missing(), timeout=60, what=lambda: f'events of cycles {missing()} (statuses: '
                   + '; '.join(f'{v}: {m.message}' for v, m in g.obs.status.items()) + ')')
    assert second.returncode is not None  # (stopped with the graph)
    with pytest.raises(KeyError):
        g.ecu_process()
    with pytest.raises(ValueError, match='closed graph'):
        g.restart_ecu()


@pytest.mark.graph
def test_a_crank_state_stamped_far_ahead_is_refused_by_plants_and_ecu(domain_id):
    """A stray CrankState stamped 1e6 s ahead (it made a plant allocate 1.46 TiB and die):
    refused and counted by every plant and the ECU; the engine runs on, on time."""
    from hvts_msgs.msg import CrankState

    from hvts_ros.nodes.common import s_to_stamp
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id) as g:
        g.run_cycles(2, timeout=120)
        pub = g.observer.create_publisher(CrankState, '/crank_state', RELIABLE)
        g.wait_for(lambda: pub.get_subscription_count() >= 3, timeout=30)
        stray = CrankState(angle=1.0, speed=314.0, speed_setpoint=314.0, crank_signal=True)
        stray.header.stamp = s_to_stamp(1e6)
        pub.publish(stray)
        g.wait_for(lambda: all(p.plant.crank_states_refused == 1 for p in g.plants)
                   and g.ecu.core.crank_states_refused == 1, timeout=30)
        c = g.cycles()
        g.run_cycles(2, timeout=120)
        later = [e for e in g.obs.events if e.cycle > c]
    assert later and all(abs(math.degrees(e.opening_angle - e.target_opening_angle)) < 1.0 for e in later)
    assert all(p.plant.valve.t < 10.0 for p in g.plants)


@pytest.mark.graph
def test_a_stray_crank_behind_the_running_clock_takes_no_actuation(domain_id, ros_context):
    """A stray participant publishes on crank_state while the engine runs: first one state
    stamped 0.001 s (it made every plant leave the clock), then a consistent clock of its own
    (a tick every 5 ms of sim time, at another angle) every 3 ms of wall time, at least BEHIND
    behind the engine's clock, for 4 engine cycles. Every plant and the ECU refuse and count each of its states; every valve
    actuates in every cycle, on time."""
    import rclpy
    from hvts_msgs.msg import CrankState

    from hvts_ros.nodes.common import s_to_stamp
    BEHIND = 0.05  # [s] of sim time the stray's clock keeps behind the engine's at least
    stray_node = rclpy.create_node('stray_crank', context=ros_context)
    try:
        with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id) as g:
            g.run_cycles(2, timeout=120)
            pub = stray_node.create_publisher(CrankState, '/crank_state', RELIABLE)
            g.wait_for(lambda: pub.get_subscription_count() >= 3, timeout=30)  # the plants (one), ECU, observer
            c0 = g.cycles() + 1  # the first cycle begun after the first stray state
            sent = 0
            while g.cycles() < c0 + 4:
                # (the stray's clock stays behind the engine's, also where a loaded host makes the
                # lockstep slower than the stray's 5 ms of sim time per 3 ms of wall time)
                if 0.001 + 0.005 * sent < g.sim_time() - BEHIND:
                    m = CrankState(angle=1.0 + 0.1 * sent, speed=314.0, speed_setpoint=314.0, crank_signal=True)
                    m.header.stamp = s_to_stamp(0.001 + 0.005 * sent)
                    pub.publish(m)
                    sent += 1
                g.spin_for(0.003)
            c_end = g.cycles()
            g.run_cycles(2, timeout=120)  # (the events of cycle c_end - 1 are in)
            events = [e for e in g.obs.events if c0 <= e.cycle < c_end]

            def counts():  # (the stray's last states may still be on the way)
                return [p.plant.crank_states_refused for p in g.plants] + [g.ecu.core.crank_states_refused]
            g.wait_for(lambda: min(counts()) >= sent, timeout=30)
            refused = counts()
    finally:
        stray_node.destroy_node()
    assert sent >= 4
    for vid in g.ids:
        assert sorted(e.cycle for e in events if e.valve_id == vid) == list(range(c0, c_end)), vid
    assert all(abs(math.degrees(e.opening_angle - e.target_opening_angle)) < 1.0 for e in events)
    assert all(abs(math.degrees(e.closing_angle - e.target_closing_angle)) < 1.0 for e in events)
    assert refused == [sent] * 3


@pytest.mark.graph
def test_a_restarted_crank_is_followed_and_the_new_run_actuates_every_cycle(domain_id):
    """The crank node destroyed mid-run and a new one started with its parameters (a crank
    restarted: a new writer, its clock from t = 0): the plants and the ECU refuse its states
    behind their time (they answer with their status, so that the new crank's start gate
    opens and its lockstep runs on) and take it again where it reaches their time, or follow
    it as a new run once the old clock has been silent for 0.5 s of wall time, whichever
    comes first (in lockstep the first); every valve then actuates in every cycle, on time."""
    from rclpy.parameter import Parameter

    from hvts_ros.nodes.crank_node import CrankNode
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id) as g:
        g.run_cycles(25, timeout=120)
        old = g.crank
        names = [n for n in old.list_parameters([], 0).names if n != 'use_sim_time']
        params = [Parameter(n, value=p.value) for n, p in zip(names, old.get_parameters(names))]
        t_old = old.t
        _destroy(g, old)
        g.crank = CrankNode(context=g.ctx, namespace=g.namespace, parameter_overrides=params)
        g._add(g.crank)
        g.wait_for(lambda: g.sim_time() > t_old + 0.1, timeout=60)
        c0 = g.cycles() + 1
        g.run_cycles(6, timeout=120)
        events = [e for e in g.obs.events if c0 <= e.cycle < c0 + 4]
        assert all(p.plant.joined and abs(p.plant.valve.t - g.crank.t) < 0.5 for p in g.plants)
    for vid in g.ids:
        assert sorted(e.cycle for e in events if e.valve_id == vid) == list(range(c0, c0 + 4)), vid
    assert all(abs(math.degrees(e.opening_angle - e.target_opening_angle)) < 1.0 for e in events)
    assert all(abs(math.degrees(e.closing_angle - e.target_closing_angle)) < 1.0 for e in events)


def _lockstep_lift(domain_id, cycles, **hosting):
    """Lift samples of each valve of a short lockstep run (1 cylinder, 2 valves, closed loop
    on), up to the crank's stop after `cycles` cycles."""
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id, keep_samples=True,
                     crank_params={'stop_after_cycles': cycles}, **hosting) as g:
        g.run_cycles(cycles, timeout=300)
        t_stop = g.sim_time()
        # every batch up to the stop (a plant holds its last, partial one until it stops)
        period = ValveParams().dt * 10
        last = SETTINGS['publish_period'].default + 0.001  # the last, partial batch of each plant
        g.wait_for(lambda: all(g.obs.samples.get(v, 0) * period >= t_stop - last for v in g.ids), timeout=60)
        status = dict(g.obs.status)
        return {v: np.array(g.obs.lift[v]) for v in g.ids}, status, t_stop


@pytest.mark.graph
@pytest.mark.slow
def test_lockstep_lift_is_bit_identical_in_every_hosting(domain_id):
    """Lockstep is deterministic by construction: the crank sends the next tick only once every
    command and every event of this one has arrived (EcuProgress against PlantStatus), and the
    ECU uses an event at a fixed tick after its seating. The same run hosted in one process, in
    one process per node, and with both plants in one plant_container gives the same lift,
    sample for sample, bit for bit, with the closed loop on."""
    runs = {name: _lockstep_lift(domain_id, 6, **kw) for name, kw in
            (('in-process', {}), ('processes', {'processes': True}),
             ('container', {'processes': True, 'plants_per_process': 2}))}
    ref, ref_status, t_stop = runs['in-process']
    assert t_stop > 0.2
    for name, (lift, status, t) in runs.items():
        assert t == t_stop, name
        for vid, y in lift.items():
            n = min(len(y), len(ref[vid]))
            assert n * ValveParams().dt * 10 >= t_stop - SETTINGS['publish_period'].default - 0.001, (name, vid, n)
            assert y.max() > 5e-3, (name, vid)  # the valve actuated
            diff = np.flatnonzero(y[:n] != ref[vid][:n])
            assert len(diff) == 0, (name, vid, f'first difference at sample {diff[:1]}, '
                                    f'largest {abs(y[:n] - ref[vid][:n]).max():.3g} m')
            assert status[vid].missed_deadlines == 0 and status[vid].lost_commands == 0, (name, status[vid])


@pytest.mark.graph
@pytest.mark.slow
def test_a_command_flood_is_counted_in_full_and_does_not_starve_the_other_valve(domain_id):
    """10000 valid OPEN/CLOSE alternations for one valve in about 1 s, from another process (a
    stray peer with a later ecu_epoch, so it takes the valve over): every command is received
    (none vanishes in a reader history), the excess over the plant's rate limit is refused as
    rate_limited (a refused command changes no sequence, so its gap is among lost_commands),
    and the cylinder's other valve, whose plant hears the flood on the cylinder's topic too,
    goes on actuating on time with no missed deadline."""
    import time

    from hvts_msgs.msg import EcuProgress
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    n_flood, vid, other = 10000, 'cyl1_intake1', 'cyl1_exhaust1'
    with EngineGraph(cylinders=1, valves_per_cylinder=2, processes=True, domain_id=domain_id) as g:
        progress = {}
        g.observer.create_subscription(EcuProgress, '/ecu_progress', lambda m: progress.update(
            zip(m.valve_ids, m.commands_sent), epoch=m.ecu_epoch), 100)
        # a writer history that holds the whole flood: a reliable KEEP_LAST writer overwrites a
        # sample the plant has not yet acknowledged once its history is full, and a plant process
        # slowed by a loaded machine would then never receive it (which is no fault of the plant)
        flood_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=n_flood, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
        pub = g.observer.create_publisher(SolenoidCommandArray, '/cyl1/solenoid_commands', flood_qos)
        g.run_cycles(2, timeout=180)
        g.wait_for(lambda: pub.get_subscription_count() >= 1 and 'epoch' in progress, timeout=30)
        c_flood = g.cycles()
        t = g.sim_time()
        epoch = progress['epoch'] + 1
        t0 = time.monotonic()
        for i in range(n_flood):
            pub.publish(SolenoidCommandArray(commands=[SolenoidCommand(
                valve_id=vid, command=SolenoidCommand.OPEN if i % 2 == 0 else SolenoidCommand.CLOSE,
                execution_time=t + 0.05 + i * 1e-5, sequence=i + 1, ecu_epoch=epoch)]))
            if i % 100 == 99:  # 100 commands every 10 ms
                g.spin_for(max(0.0, t0 + (i + 1) * 1e-4 - time.monotonic()))

        def accounted():
            s = g.obs.status.get(vid)
            # (the ECU's count in its newest progress: it may have sent more since)
            return s is not None and s.commands_received >= progress[vid] + n_flood
        g.wait_for(accounted, timeout=120)  # every command received
        g.run_cycles(3, timeout=180)
        # the excess refused on arrival, counted by reason, reported at WARN: past the rate limit
        # (rate_limited), numbers beyond what the rate lets a stream reach (sequence_jump), and,
        # once the flood's stream took no command for an engine cycle while the ECU's went on,
        # the flood's epoch left for the live stream (stale_sender)
        reasons = ('rejected_rate_limited', 'rejected_sequence_jump', 'rejected_stale_sender')
        g.wait_for(lambda: sum(int((g.diagnostic(f'hvts/plant/{vid}') or (0, '', {}))[2].get(k, 0))
                               for k in reasons) > n_flood // 2, timeout=30)
        # the other valve's two whole cycles after the flood: the exhaust event of the second seats
        # after the crank state that ended run_cycles (it came after the diagnostics on a loaded host)
        g.wait_for(lambda: len([e for e in g.obs.events if e.valve_id == other and e.cycle > c_flood]) >= 2,
                   timeout=60)
        st, so = g.obs.status[vid], g.obs.status[other]
        lvl, msg, kv = g.diagnostic(f'hvts/plant/{vid}')
        later = [e for e in g.obs.events if e.valve_id == other and e.cycle > c_flood]
    print(f'flood of {n_flood}: {st.commands_received} received by {vid}, {st.lost_commands} lost '
          f"(counted), {', '.join(f'{kv[k]} {k[9:]}' for k in reasons)}; {other}: {so.missed_deadlines} missed")
    assert lvl >= 1 and 'rejected commands' in msg, (lvl, msg)
    assert so.missed_deadlines == 0 and so.rejected_commands == 0 and so.lost_commands == 0, so
    assert len(later) >= 2, (so, [e.cycle for e in later], c_flood)  # the two whole cycles after it
    for e in later:
        assert abs(math.degrees(e.opening_angle - e.target_opening_angle)) < 1.0
        assert abs(math.degrees(e.closing_angle - e.target_closing_angle)) < 1.0
