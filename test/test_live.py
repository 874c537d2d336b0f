"""The engine on standard live topics: joint_state_node in a lockstep graph (sensor_msgs/JointState
against the ValveState samples and crank states of the same stamps), `hvts view` as a Foxglove
WebSocket server (a real client: foxglove.sdk.v1 handshake, advertised channels, CDR message data),
and the shipped Foxglove layout against both."""
import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hvts_ros.engine import valve_ids
from hvts_ros.harness import EngineGraph
from hvts_ros.joint_states import CRANK_JOINT
from hvts_ros.nodes.common import RELIABLE
from hvts_ros.schema import CRANK_STATE_TOPIC, JOINT_STATES_TOPIC, state_topic

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / 'config' / 'foxglove_layout.json'
TICK_NS = 5_000_000  # the default tick period [ns]


def ns_of(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def layout_series():
    """Every message path of the shipped layout's panels."""
    cfg = json.loads(LAYOUT.read_text())['configById']
    paths = []
    for panel in cfg.values():
        paths += [s['value'] for s in panel.get('paths', [])]
        if 'xAxisPath' in panel:
            paths.append(panel['xAxisPath']['value'])
        if 'topicPath' in panel:
            paths.append(panel['topicPath'])
    return cfg, paths


def test_the_layout_is_json_and_its_joint_indices_name_the_default_engine_valves():
    cfg, paths = layout_series()
    assert paths and {p.split('.')[0] for p in paths} == {'/joint_states', '/crank_state'}
    names = [CRANK_JOINT, *valve_ids(4, 4)]  # the joint order of joint_state_node for the default engine
    labelled = 0
    for panel in cfg.values():
        for s in panel.get('paths', []):
            if s['value'].startswith('/joint_states.position['):
                i = int(s['value'].split('[')[1].rstrip(']'))
                assert s['label'] == names[i], s
                labelled += 1
    assert labelled >= 4


@pytest.mark.graph
def test_joint_states_carry_the_crank_state_and_the_valve_samples_of_their_stamp():
    from hvts_msgs.msg import CrankState, ValveState
    from sensor_msgs.msg import JointState
    with EngineGraph(cylinders=1, rpm=3000.0, joint_states=True) as g:
        got, samples, crank = [], {v: {} for v in g.ids}, {}

        def on_state(m):
            samples[m.valve_id].update(zip((round(t * 1e9) for t in m.time), zip(m.lift, m.velocity)))
        obs = g.observer
        obs.create_subscription(JointState, JOINT_STATES_TOPIC, got.append, RELIABLE)
        obs.create_subscription(CrankState, CRANK_STATE_TOPIC,
                                lambda m: crank.__setitem__(ns_of(m.header.stamp), (m.angle, m.speed)), RELIABLE)
        for v in g.ids:
            obs.create_subscription(ValveState, state_topic(v, g.namespace), on_state, RELIABLE)
        g.run_cycles(3)
        g.spin_for(0.5)
    assert len(got) >= 20
    stamps = [ns_of(m.header.stamp) for m in got]
    assert all(b - a == TICK_NS for a, b in zip(stamps, stamps[1:]))  # one per tick, in order, none lost
    compared, peak = 0, 0.0
    for m, t in zip(got, stamps):
        assert list(m.name) == [CRANK_JOINT, *g.ids]
        assert len(m.position) == len(m.velocity) == 1 + len(g.ids) and len(m.effort) == 0
        if t in crank:
            assert (m.position[0], m.velocity[0]) == crank[t]
        for i, v in enumerate(g.ids, start=1):
            if t in samples[v]:
                lift, vel = samples[v][t]
                assert m.position[i] == pytest.approx(lift, rel=1e-9, abs=1e-12), (v, t)
                assert m.velocity[i] == pytest.approx(vel, rel=1e-9, abs=1e-9), (v, t)
                compared += 1
                peak = max(peak, m.position[i])
    assert compared >= 0.9 * len(got) * len(g.ids)
    assert peak > 5e-3  # the valves opened: the comparison covered lifts, not only valves at rest


@pytest.mark.graph
def test_hvts_view_serves_the_joint_states_over_the_foxglove_websocket_protocol():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from websockets.sync.client import connect
    # no joint_state_node: hvts view computes them, for the valves it finds on the graph (no
    # --cylinders: it computed 16 valves beside this 2-valve engine, 14 of them NaN)
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000.0) as g:
        view = subprocess.Popen([sys.executable, '-m', 'hvts_ros.cli', 'view', '--domain-id', str(g.domain_id),
                                 '--port', '0', '--wait', '1.0'],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ, PYTHONUNBUFFERED='1'))
        try:
            line = view.stdout.readline()
            assert 'ws://127.0.0.1:' in line, (line, view.stderr.read() if view.poll() is not None else '')
            url = 'ws://' + line.split('ws://')[1].split()[0]
            # the engine runs only while this process spins it: not before the view's joint state
            # node subscribes every valve's state (else its first ticks could precede the first
            # samples it gets, NaN by design: JointStateCore's `unheard`), so that it hears the
            # engine from its first tick on; the graph is read without a spin
            end = time.monotonic() + 60.0  # a guard against a hang, not a performance limit
            while min(g.observer.count_subscribers(state_topic(v, g.namespace)) for v in g.ids) < 2:
                assert time.monotonic() < end and view.poll() is None, 'the view subscribed no valve state'
                time.sleep(0.05)
            with connect(url, subprotocols=['foxglove.sdk.v1'], open_timeout=30) as ws:
                assert ws.subprotocol == 'foxglove.sdk.v1'
                info = json.loads(ws.recv(timeout=30))
                assert info['op'] == 'serverInfo'
                channels = {}
                while set(channels) != {'/joint_states', '/crank_state'}:
                    msg = json.loads(ws.recv(timeout=30))
                    if msg['op'] == 'advertise':
                        channels.update({c['topic']: c for c in msg['channels']})
                js = channels['/joint_states']
                assert (js['encoding'], js['schemaEncoding'], js['schemaName']) == (
                    'cdr', 'ros2msg', 'sensor_msgs/msg/JointState')
                assert 'float64[] position' in js['schema'] and 'MSG: std_msgs/Header' in js['schema']
                assert channels['/crank_state']['schemaName'] == 'hvts_msgs/msg/CrankState'
                _, paths = layout_series()  # the layout asks for nothing the server does not offer
                assert {p.split('.')[0] for p in paths} <= set(channels)
                ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': 7, 'channelId': js['id']}]}))
                received = []
                end = time.monotonic() + 120.0  # a guard against a hang, not a performance limit
                while len(received) < 20 and time.monotonic() < end:
                    g.spin_for(0.05)  # the lockstep engine moves only while this process spins it
                    try:
                        while True:
                            data = ws.recv(timeout=0.01)
                            if isinstance(data, bytes):
                                received.append(data)
                    except TimeoutError:
                        pass
            assert len(received) >= 20, f'{len(received)} messages; view stderr: {view.stderr.read()[-2000:]}'
        finally:
            view.send_signal(signal.SIGINT)
            rc = view.wait(timeout=30)
    assert rc == 0
    last = None
    for data in received:
        op, sub, ts = struct.unpack_from('<BIQ', data)
        assert (op, sub) == (0x01, 7)  # messageData of our subscription
        m = deserialize_message(data[13:], JointState)
        assert list(m.name) == [CRANK_JOINT, 'cyl1_intake1', 'cyl1_exhaust1']
        # NaN only at the first tick, t = 0, before the plants' first samples (one step later):
        # JointStateCore's `unheard`, by design
        assert not any(math.isnan(x) for x in m.position[1:]) or ts == 0, (ts, list(m.position))
        assert not math.isnan(m.position[0])
        assert ts == ns_of(m.header.stamp)  # log time = sim time of the tick
        assert last is None or ts > last
        last = ts
        assert 0.0 <= m.position[0] < 4 * math.pi and m.velocity[0] > 0.0


@pytest.mark.slow
def test_hvts_bench_live_starts_the_joint_state_node_and_the_server(domain_id, tmp_path):
    out = tmp_path / 'out'
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'bench', '--live', '--live-port', '0', '--processes',
                        '--plants-per-process', '2', '--cylinders', '1', '--valves-per-cylinder', '2',
                        '--cycles', '4', '--no-record', '--out', str(out), '--domain-id', str(domain_id)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    banner = next(line for line in p.stdout.splitlines() if 'Foxglove WebSocket server on' in line)
    assert 'ws://127.0.0.1:' in banner and '/joint_states' in banner and '/crank_state' in banner
    assert 'foxglove_layout.json' in banner
    cpu = json.loads((out / 'summary.json').read_text())['cpu_cores']
    assert 'joint_state_node' in cpu  # its own process, beside crank, ECU and the plant container


def test_hvts_view_on_a_taken_port_is_one_error_line_and_exit_code_2(domain_id):
    import foxglove
    taken = foxglove.start_server(host='127.0.0.1', port=0, context=foxglove.Context())
    port = taken.port
    try:
        p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', 'view', '--port', str(port),
                            '--domain-id', str(domain_id)], capture_output=True, text=True, timeout=120)
    finally:
        taken.stop()
    assert p.returncode == 2, p.stderr
    assert f"parameter '--port' = {port} is invalid" in p.stderr and 'Traceback' not in p.stderr


@pytest.mark.unit
def test_the_engines_valves_are_the_state_topics_of_its_namespace_in_engine_order():
    from hvts_ros.engine import valves_in_graph
    vs = ['hvts_msgs/msg/ValveState']
    topics = [('/cyl2_exhaust1/state', vs), ('/cyl1_exhaust1/state', vs), ('/cyl1_intake1/state', vs),
              ('/cyl1_intake1/state_x', vs), ('/cyl1/solenoid_commands', ['hvts_msgs/msg/SolenoidCommandArray']),
              ('/cyl3_intake1/state', ['std_msgs/msg/String']), ('/engine_b/cyl4_intake1/state', vs),
              ('/cyl17_intake1/state', vs), ('/cyl1_intake3/state', vs), ('/crank_state', ['hvts_msgs/msg/CrankState'])]
    assert valves_in_graph(topics) == ['cyl1_intake1', 'cyl1_exhaust1', 'cyl2_exhaust1']
    assert valves_in_graph(topics, '/engine_b') == ['cyl4_intake1']
    assert valves_in_graph(topics, '/engine_c') == []


@pytest.mark.parametrize('command', ['view', 'bench'])
def test_view_and_bench_bound_the_domain_id_alike(command):
    p = subprocess.run([sys.executable, '-m', 'hvts_ros.cli', command, '--domain-id', '200'],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "parameter '--domain-id' = 200 is invalid: allowed [0, 101]" in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_a_live_bench_without_cycles_runs_until_ctrl_c(domain_id, tmp_path):
    """--live without --cycles: the engine runs on (it stopped after the default 10 cycles,
    about a second after the clock started, before a viewer could connect) until SIGINT,
    which ends the run with exit code 0."""
    p = subprocess.Popen([sys.executable, '-m', 'hvts_ros.cli', 'bench', '--live', '--live-port', '0',
                          '--cylinders', '1', '--valves-per-cylinder', '2', '--no-record',
                          '--out', str(tmp_path / 'out'), '--domain-id', str(domain_id)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        cycle, lines = 0, []
        while cycle < 20:
            line = p.stdout.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith('[bench] sim ') and ' cycle ' in line:
                cycle = int(line.split(' cycle ')[1].split('/')[0])
        assert cycle >= 20, ''.join(lines)  # on past the default 10 cycles
        assert any('until Ctrl-C' in line for line in lines), ''.join(lines)
        p.send_signal(signal.SIGINT)
        rc = p.wait(timeout=120)
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert rc == 0 and 'live run ended at sim time' in err and 'Traceback' not in err, err
    # a live run is not judged: its end says what came of it (valve events, WARN/ERROR lines logged)
    (end,) = [line for line in err.splitlines() if 'live run ended' in line]
    events = int(end.split(' valve events')[0].rsplit(' ', 1)[1])
    assert events >= 2 * 18, end  # every valve in each complete cycle of the 20 and more
    logged = sum(1 for f in (tmp_path / 'out' / 'logs').glob('*.log') for line in f.read_text().splitlines()
                 if line.startswith(('[WARN]', '[ERROR]', '[FATAL]')))
    assert (f'{logged} WARN/ERROR lines in the node logs' in end) == (logged > 0), end
