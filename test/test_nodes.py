"""The node suite on real rclpy, for what only a graph shows: in process (one executor) and
as one OS process per node, lockstep determinism, parameters over the parameter services.
Scheduling, closed loop, partial lift and speed steps are tested without DDS in
test_ecu_core.py."""
import math

import pytest

from hvts_ros.engine import angle_error
from hvts_ros.harness import EngineGraph


@pytest.mark.graph
def test_end_to_end_valves_open_close_and_ecu_hits_targets(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id) as g:
        g.run_cycles(5, timeout=180)
        g.spin_for(0.2)
        events = list(g.obs.events)
        status = dict(g.obs.status)
    assert {e.valve_id for e in events} == {'cyl1_intake1', 'cyl1_exhaust1'}
    assert all(s.missed_deadlines == 0 and s.rejected_commands == 0 for s in status.values())
    for e in events:
        assert e.opening_time > e.open_command_time  # opens after its command
        assert e.peak_lift > 0.95 * 8e-3  # full lift at 3000 rpm
        assert e.seating_time > e.closing_time > e.opening_time
        assert e.seating_velocity < 0.3
    late = [e for e in events if e.cycle >= 2]
    assert late
    for e in late:
        assert abs(math.degrees(angle_error(e.opening_angle, e.target_opening_angle))) < 1.0
        assert abs(math.degrees(angle_error(e.closing_angle, e.target_closing_angle))) < 1.0


def _lift_trace(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=4000, domain_id=domain_id,
                     keep_samples=True) as g:
        g.run_cycles(4, timeout=180)  # (0.12 s of sim time at least: 1200 samples a valve)
        for p in g.plants:
            p.finish()
        # every sample each plant published, however long the host takes to bring them
        g.wait_for(lambda: all(len(g.obs.lift.get(p.valve_id, ())) >= p.plant.samples_published for p in g.plants),
                   timeout=30, what=lambda: 'samples missing: ' + ', '.join(
                       f'{p.valve_id} {len(g.obs.lift.get(p.valve_id, ()))} of {p.plant.samples_published}'
                       for p in g.plants))
        return {k: list(v) for k, v in g.obs.lift.items()}


@pytest.mark.graph
def test_lockstep_runs_are_deterministic(domain_id):
    a = _lift_trace(domain_id)
    b = _lift_trace(domain_id + 1)
    assert set(a) == {'cyl1_intake1', 'cyl1_exhaust1'}
    for k in a:
        n = min(len(a[k]), len(b[k]))
        assert n > 1000
        assert a[k][:n] == b[k][:n]


@pytest.mark.graph
def test_run_time_speed_change_followed_and_invalid_rejected(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id) as g:
        g.run_cycles(1, timeout=120)
        ok = g.set_params(g.crank, engine_speed_rpm=5000.0, speed_ramp_rpm_per_s=1e5)
        assert ok[0].successful
        bad = g.set_params(g.crank, engine_speed_rpm=-10.0)
        assert not bad[0].successful and 'engine_speed_rpm' in bad[0].reason and '-10' in bad[0].reason
        bad2 = g.set_params(g.plants[0], rod_diameter=0.02)
        assert not bad2[0].successful and 'rod_diameter' in bad2[0].reason
        assert g.plants[0].plant.params.rod_diameter == 0.006  # unchanged
        g.run_cycles(3, timeout=180)
        rpm = g.obs.crank.speed * 60 / (2 * math.pi)
        assert abs(rpm - 5000.0) < 1.0
        assert g.crank.get_parameter('engine_speed_rpm').value == 5000.0
        # a wait that does not come true says what it still misses
        with pytest.raises(TimeoutError, match=r'harness: no event of cyl9 within 0.2 s'):
            g.wait_for(lambda: False, timeout=0.2, what=lambda: 'no event of cyl9')
        with pytest.raises(TimeoutError, match=r'harness: condition not met within 0.2 s'):
            g.wait_for(lambda: False, timeout=0.2)


@pytest.mark.graph
@pytest.mark.slow
def test_multiprocess_realtime_short_run(domain_id):
    """One process per node (both plants composed in one plant_container process:
    test_node_processes_share_the_harness_session_...)."""
    g = EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, mode='realtime',
                    processes=True, domain_id=domain_id, plants_per_process=1)
    try:
        g.spin_for(0.3)
        g.run_cycles(3, timeout=120)
        g.spin_for(0.3)
        # (a command that arrives late on a loaded machine shortens an actuation: the
        # full lift is asserted for one of them, not for all)
        assert len(g.obs.events) >= 2 and max(e.peak_lift for e in g.obs.events) > 7.5e-3
        # missed deadlines in real time depend on the load of this shared machine: they are
        # measured by benchmarks/, here only reported
        assert set(g.obs.status) == {'cyl1_intake1', 'cyl1_exhaust1'}
        assert {e.valve_id for e in g.obs.events} == {'cyl1_intake1', 'cyl1_exhaust1'}
        procs = list(g.procs)
        assert len([p for p in procs if p.hvts_valves]) == 2
    finally:
        g.close()
    assert procs and all(p.returncode is not None for p in procs)


@pytest.mark.graph
def test_plant_parameters_reach_the_ecu_feed_forward(domain_id):
    """A plant with a lower supply pressure (its own ROS parameter): the ECU reads it from the
    plant's parameter service and follows a change on /parameter_events; its feed-forward
    delays are those of the plant's parameters."""
    from hvts_ros.ecu import delay_table
    from hvts_ros.model.params import ValveParams
    with EngineGraph(cylinders=1, valves_per_cylinder=2, rpm=3000, domain_id=domain_id,
                     plant_params={'supply_pressure': 12.5e6}) as g:
        v = g.ecu.valves['cyl1_intake1']
        g.wait_for(lambda: v.params.supply_pressure == 12.5e6, timeout=30)
        assert v.table is delay_table(ValveParams(supply_pressure=12.5e6))
        t_known = g.sim_time()

        def after():
            return [e for e in g.obs.events if e.valve_id == 'cyl1_intake1' and e.open_command_time > t_known + 0.03]
        g.wait_for(after, timeout=120)
        first = after()[0]
        assert abs(math.degrees(angle_error(first.opening_angle, first.target_opening_angle))) < 0.05
        (r,) = g.set_params(g.plants[0], supply_pressure=14e6)
        assert r.successful
        g.wait_for(lambda: g.ecu.valves[g.plants[0].valve_id].params.supply_pressure == 14e6, timeout=30)


def _socket_buffers(pid: int) -> dict[int, int]:
    """{local port: receive buffer size [B]} of the UDP sockets of process pid (ss, iproute2)."""
    import re
    import subprocess
    out = subprocess.run(['ss', '-uanmp'], capture_output=True, text=True, check=True).stdout
    sizes, port = {}, None
    for line in out.splitlines():
        if 'users:' in line:
            port = int(line.split()[3].rsplit(':', 1)[1]) if f'pid={pid},' in line else None
        elif port is not None and 'skmem:' in line:
            sizes[port] = int(re.search(r'rb(\d+)', line).group(1))
    return sizes


def _may(change) -> bool:
    """Whether this process may make a scheduling change, change(pid), to another process
    (tried on a throwaway one)."""
    import subprocess
    p = subprocess.Popen(['sleep', '5'])
    try:
        change(p.pid)
        return True
    except OSError:
        return False
    finally:
        p.kill()
        p.wait()


def _may_lower_nice() -> bool:
    """Whether this process may lower a nice value (CAP_SYS_NICE; root in a container may not)."""
    import os
    return _may(lambda pid: os.setpriority(os.PRIO_PROCESS, pid, -10))


def _may_use_sched_fifo() -> bool:
    """Whether this process may put a thread in SCHED_FIFO at the crank's priority
    (CAP_SYS_NICE, or an RLIMIT_RTPRIO that reaches it)."""
    import os

    from hvts_ros.nodes.crank_node import CRANK_RT_PRIORITY
    return _may(lambda pid: os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(CRANK_RT_PRIORITY)))


@pytest.mark.slow
def test_node_processes_share_the_harness_session_rank_by_priority_and_get_large_socket_buffers(
        domain_id, tmp_path):
    """Both plants composed in one plant_container process, in real time: every valve actuates
    and reports its status. Each node process in a session of its own (start_new_session) made
    every nice value moot: the kernel's autogroups weigh sessions against each other, so the
    crank's nice -10 ranked it against nothing. In real time the recorder runs OBSERVER_NICENESS nicer than the engine, and
    every participant has the Fast DDS profile's 4 MiB socket buffers: with the system's 208 KiB
    the sockets of a process held back a few tens of ms overflowed (736-878 RcvbufErrors in
    /proc/net/snmp per 30 s recorded real-time run), and a lost reliable sample waits for its
    repair."""
    import os

    from hvts_ros.dds import ENV, PROFILES
    from hvts_ros.harness import OBSERVER_NICENESS
    from hvts_ros.nodes.crank_node import CRANK_RT_PRIORITY
    g = EngineGraph(cylinders=1, valves_per_cylinder=2, mode='realtime', processes=True, plants_per_process=2,
                    record=tmp_path / 'bag', domain_id=domain_id)
    with g:
        g.spin_for(0.3)
        g.run_cycles(3, timeout=120)
        g.spin_for(0.3)
        # both plants in one plant_container process run in real time: every valve actuates (a
        # command that arrives late on a loaded machine shortens an actuation: full lift is
        # asserted for one), and each reports its status
        assert len(g.obs.events) >= 2 and max(e.peak_lift for e in g.obs.events) > 7.5e-3
        assert set(g.obs.status) == {e.valve_id for e in g.obs.events} == {'cyl1_intake1', 'cyl1_exhaust1'}
        assert len([p for p in g.procs if p.hvts_valves]) == 1
        procs = list(g.procs)
        by_exe = {p.hvts_exe: p.pid for p in g.procs}
        assert set(by_exe) >= {'crank_node', 'ecu_node', 'plant_container', 'recorder_node'}
        for pid in by_exe.values():
            assert os.getsid(pid) == os.getsid(0) and os.getpgid(pid) == pid  # own group, our session
        base = os.getpriority(os.PRIO_PROCESS, 0)
        assert os.getpriority(os.PRIO_PROCESS, by_exe['recorder_node']) == base + OBSERVER_NICENESS
        assert os.getpriority(os.PRIO_PROCESS, by_exe['plant_container']) == base
        crank = by_exe['crank_node']
        tids = [int(t) for t in os.listdir(f'/proc/{crank}/task')]
        policy = {os.sched_getscheduler(t) for t in tids}
        nice = {os.getpriority(os.PRIO_PROCESS, t) for t in tids}
        fifo = _may_use_sched_fifo()
        if fifo:  # every thread of the crank in real time before everything else
            assert policy == {os.SCHED_FIFO}, policy
            assert {os.sched_getparam(t).sched_priority for t in tids} == {CRANK_RT_PRIORITY}
        else:
            assert policy == {os.SCHED_OTHER}, policy
            assert nice == ({-10} if _may_lower_nice() else {base}), nice
        # a clock ten times real time (a 0.25 ms timer) keeps the crank busy: not in SCHED_FIFO,
        # where it would take a core from everything else; back in it at real time
        for rtf, want in ((10.0, os.SCHED_OTHER), (1.0, os.SCHED_FIFO if fifo else os.SCHED_OTHER)):
            (r,) = g.set_remote_params('crank_node', real_time_factor=rtf)
            assert r.successful, r.reason
            g.spin_for(0.2)
            tids = [int(t) for t in os.listdir(f'/proc/{crank}/task')]
            assert {os.sched_getscheduler(t) for t in tids} == {want}, (rtf, want)
            if want == os.SCHED_OTHER:
                assert {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == ({-10} if _may_lower_nice() else {base})
        assert all(os.sched_getscheduler(pid) == os.SCHED_OTHER for exe, pid in by_exe.items() if exe != 'crank_node')
        for pid in by_exe.values():
            env = open(f'/proc/{pid}/environ', 'rb').read().split(b'\0')
            assert f'{ENV}={PROFILES}'.encode() in env
        want = 2 * min(4194304, int(open('/proc/sys/net/core/rmem_max').read()))  # Linux doubles it
        base_port = 7400 + 250 * domain_id  # RTPS: the domain's well-known ports (the listen sockets)
        listen = {port: b for port, b in _socket_buffers(by_exe['plant_container']).items()
                  if base_port <= port < base_port + 250}
        assert len(listen) >= 2 and min(listen.values()) >= want, listen
    assert procs and all(p.returncode is not None for p in procs)  # every node process gone with the graph


@pytest.mark.graph
@pytest.mark.parametrize('processes', [False, True])
@pytest.mark.slow
def test_the_plants_of_one_process_send_one_status_a_tick(domain_id, processes):
    """The lockstep handshake takes one PlantStatus per plant process and tick, an entry per
    valve (it took one message per plant: 16 a tick for the default engine); a report after a
    command array heard is one more message, with the entries of the valves it commanded. The
    events of a tick go out in one ValveEventArray (the two intake valves, and the two exhaust
    valves, of the cylinder seat in the same tick), stamped with the tick, each event with its
    seating time in that tick, and none lost: the observer has each of them once."""
    from collections import Counter, defaultdict

    from hvts_msgs.msg import CrankState, PlantStatus, SolenoidCommandArray, ValveEventArray

    from hvts_ros.nodes.common import RELIABLE
    from hvts_ros.wire import stamp_to_s, status_entries
    per_stamp = defaultdict(list)
    sent = Counter()  # crank states heard per stamp (a tick that waited 0.1 s goes out again)
    arrays = []  # (stamp, the valves it commanded) of each command array heard
    with EngineGraph(cylinders=1, valves_per_cylinder=4, domain_id=domain_id, processes=processes,
                     plants_per_process=4) as g:
        g.observer.create_subscription(
            PlantStatus, '/plant_status',
            lambda m: per_stamp[stamp_to_s(m.header.stamp)].append(sorted(e.valve_id for e in status_entries(m))),
            RELIABLE)
        g.observer.create_subscription(CrankState, '/crank_state', lambda m: sent.update([stamp_to_s(m.header.stamp)]),
                                       RELIABLE)
        commands = g.observer.create_subscription(SolenoidCommandArray, '/cyl1/solenoid_commands',
                                                  lambda m: arrays.append((stamp_to_s(m.header.stamp),
                                                                           sorted({c.valve_id for c in m.commands}))),
                                                  RELIABLE)
        event_arrays = []  # (stamp, [(valve, seating time, open_sequence)])
        g.observer.create_subscription(
            ValveEventArray, '/valve_events',
            lambda m: event_arrays.append((stamp_to_s(m.header.stamp), [
                (e.valve_id, stamp_to_s(e.header.stamp), e.open_sequence) for e in m.events])), RELIABLE)
        # the clock runs from the graph's start: the ticks counted are those after the first array
        # this reader hears (the ECU's writer sends it every array written after it matched the
        # reader, reliably and in order; that the reader sees the writer does not say the writer
        # has matched it yet: on a loaded host arrays came in the window and not to this reader)
        g.wait_for(lambda: commands.get_publisher_count() >= 1 and arrays, timeout=30)
        t_heard = arrays[0][0]
        # 22 ticks past it, 2.75 cycles of 40 ms (run_cycles(3) counts from the cycle heard now:
        # a reader that matched late in a cycle got 11 ticks past t_heard)
        g.wait_for(lambda: g.sim_time() >= t_heard + 0.11, timeout=120)
    ticks = [t for t in sorted(per_stamp) if t > t_heard][:-2]  # (the first and last ticks may be cut)
    assert len(ticks) >= 15 and arrays  # of the 22 ticks in 5 ms
    reports = [ids for t in ticks for ids in per_stamp[t]]
    for t in ticks:  # each tick's report of the whole process
        assert sorted(g.ids) in per_stamp[t], (t, per_stamp[t])
    # the others: one after each array heard, the valves it commanded, and one for each crank
    # state sent again (the plants answer a repeat with their status: a loaded host holds a tick
    # back for REPEAT_AFTER now and then)
    assert all(ids == sorted(g.ids) or ids in [a for _, a in arrays] for ids in reports), (reports, arrays)
    repeats = sum(sent[t] - 1 for t in ticks if sent[t] > 1)
    assert len(reports) <= len(ticks) + len(arrays) + repeats, (len(reports), len(ticks), len(arrays), repeats)
    stamps = [t for t, _ in event_arrays]
    assert len(set(stamps)) == len(stamps) and all(events for _, events in event_arrays), event_arrays
    tick = 0.005
    assert all(t - tick - 1e-9 <= seated <= t + 1e-9 for t, events in event_arrays for _, seated, _ in events)
    heard = Counter((v, seq) for _, events in event_arrays for v, _, seq in events)
    assert max(len(events) for _, events in event_arrays) >= 2 and set(heard.values()) == {1}
    assert set(heard) <= {(e.valve_id, e.open_sequence) for e in g.obs.events}, (heard, g.obs.events)

@pytest.mark.graph
@pytest.mark.slow
def test_garbage_from_a_command_writer_that_keeps_a_history_is_refused_by_the_container(domain_id):
    """A writer of a cylinder's command topic that keeps a history (TRANSIENT_LOCAL, as the ECU's:
    the container's live reader and its reader of the command history both match it) and sends
    bytes that are no SolenoidCommandArray: the plant_container refuses them (logged) and runs on,
    every valve actuating after them. (The garbage reaches the container once its readers have
    discovered the new writer: in lockstep that may take more cycles than the few milliseconds of
    wall time four cycles of two valves last, so the cycles run until the refusal is logged.)"""
    import time
    from collections import Counter

    from hvts_msgs.msg import SolenoidCommandArray

    from hvts_ros.nodes.plant_node import COMMAND_HISTORY_QOS
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id, processes=True,
                     plants_per_process=2) as g:
        g.run_cycles(1, timeout=120)
        (container,) = [p for p in g.procs if p.hvts_exe == 'plant_container']
        hostile = g.observer.create_publisher(SolenoidCommandArray, '/cyl1/solenoid_commands', COMMAND_HISTORY_QOS)
        for junk in (b'\x00\x01\x00\x00garbage', b'\x00\x01\x00\x00' + b'\xff' * 64):
            hostile.publish(junk)
        end = time.monotonic() + 30.0
        while 'malformed message(s) refused' not in g.log_tail(container, 20000) and time.monotonic() < end:
            g.run_cycles(1, timeout=120)
        before = Counter(e.valve_id for e in g.obs.events)
        g.run_cycles(4, timeout=120)
        after = Counter(e.valve_id for e in g.obs.events)
        assert container.poll() is None
        log = g.log_tail(container, 20000)
    assert 'malformed message(s) refused' in log, log[-2000:]
    assert sorted(after) == sorted(g.ids) and all(after[v] >= before.get(v, 0) + 3 for v in g.ids), (before, after)


@pytest.mark.parametrize('plants_per_process', [2, 1])
def test_the_command_history_readers_go_once_the_plants_joined_and_come_for_a_new_writer(domain_id,
                                                                                       plants_per_process):
    """A plant process (a container of both valves of cyl1, or a lone plant_node each) reads each
    cylinder's command history only while it can bring a command the live reader missed
    (CommandHistory): a TRANSIENT_LOCAL reader on the command topic while the plants join, none
    HISTORY_KEPT_FOR after (it would hear every command twice), one again once a new writer that
    keeps a history appears (an ECU that restarts), gone again after; the valves actuate
    throughout."""
    import time

    from hvts_msgs.msg import SolenoidCommandArray

    from hvts_ros.nodes.plant_node import COMMAND_HISTORY_QOS, HISTORY_KEPT_FOR
    topic = '/cyl1/solenoid_commands'

    def history_readers(g):
        return sorted(i.node_name for i in g.observer.get_subscriptions_info_by_topic(topic)
                      if i.qos_profile.durability.name == 'TRANSIENT_LOCAL')

    def settle(g, want, timeout=10.0):  # (the engine runs meanwhile: the container looks at each crank state)
        end = time.monotonic() + timeout
        while history_readers(g) != want and time.monotonic() < end:
            g.run_cycles(1, timeout=120)
        return history_readers(g)

    readers = ['plant_container_takes'] if plants_per_process == 2 else ['plant_node_takes'] * 2
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id, processes=True,
                     plants_per_process=plants_per_process) as g:
        g.run_cycles(1, timeout=120)
        assert settle(g, [], 3 * HISTORY_KEPT_FOR + 5.0) == []
        writer = g.observer.create_publisher(SolenoidCommandArray, topic, COMMAND_HISTORY_QOS)
        assert settle(g, readers, 20.0) == readers
        assert settle(g, [], 3 * HISTORY_KEPT_FOR + 5.0) == []
        from collections import Counter
        before = Counter(e.valve_id for e in g.obs.events)
        g.run_cycles(4, timeout=120)
        after = Counter(e.valve_id for e in g.obs.events)
        g.observer.destroy_publisher(writer)
    assert sorted(after) == sorted(g.ids) and all(after[v] >= before.get(v, 0) + 3 for v in g.ids), (before, after)


@pytest.mark.graph
def test_a_plant_takes_its_commands_at_each_crank_state_in_real_time_and_each_as_it_comes_in_lockstep(
        ros_context, spin_nodes):
    """A plant that reports every status_period (real time) takes its cylinder's command arrays at
    each crank state, from a reader no executor spins (LiveCommands), and every LIVE_TAKE_PERIOD
    while the clock stands; set to report after every
    tick (status_period 0, the lockstep's) at run time, it takes each as it comes, and no command
    is lost or counted twice across the change, a refused one neither (the reader it had goes
    LIVE_OVERLAP after the callback's subscription has brought an array)."""
    import time

    from hvts_msgs.msg import CrankState, SolenoidCommand, SolenoidCommandArray
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from hvts_ros.nodes.common import RELIABLE, s_to_stamp
    from hvts_ros.nodes.plant_node import COMMAND_QOS, PlantNode
    plant = PlantNode(valve_id='cyl1_intake1', namespace='/cyl1_intake1', context=ros_context,
                      parameter_overrides=[Parameter('status_period', value=0.1)])
    ecu = Node('test_ecu', context=ros_context)
    commands = ecu.create_publisher(SolenoidCommandArray, '/cyl1/solenoid_commands', COMMAND_QOS)
    crank = ecu.create_publisher(CrankState, '/crank_state', RELIABLE)
    spin = spin_nodes(plant, ecu)
    live = plant.live
    assert set(live.taken) == {'/cyl1/solenoid_commands'} and not live.prompt
    assert spin(10.0, lambda: commands.get_subscription_count() >= 1 and crank.get_subscription_count() >= 1)
    epoch = time.time_ns() - 10**9
    sent = iter(range(1, 100))

    def send_command(execution_time=0.5):
        c = SolenoidCommand(valve_id='cyl1_intake1', command=SolenoidCommand.OPEN, execution_time=execution_time,
                            sequence=next(sent), ecu_epoch=epoch)
        c.header.stamp = s_to_stamp(0.0)
        commands.publish(SolenoidCommandArray(header=c.header, commands=[c]))

    ticks = iter(range(1, 100))

    def send_crank_state():
        m = CrankState(speed=314.0, speed_setpoint=314.0)
        m.header.stamp = s_to_stamp(0.005 * next(ticks))
        crank.publish(m)

    received = lambda: plant.plant.commands_received  # noqa: E731
    send_crank_state()
    assert spin(5.0, lambda: plant.plant.crank.states)
    send_command()
    send_crank_state()  # (the command is taken at the crank state that comes after it)
    assert spin(5.0, lambda: received() == 1)
    send_command()  # (with the clock standing: taken within LIVE_TAKE_PERIOD all the same)
    assert spin(5.0, lambda: received() == 2)
    plant.set_parameters([Parameter('status_period', value=0.0)])
    assert '/cyl1/solenoid_commands' in live.prompt
    assert spin(10.0, lambda: live.prompt['/cyl1/solenoid_commands'].get_publisher_count() >= 1)
    send_command()
    assert spin(5.0, lambda: received() == 3)  # (by the callback; its copy in the reader beside it not again)
    send_command(execution_time=math.nan)  # (a refused command through both readers: counted once)
    send_crank_state()
    assert spin(5.0, lambda: received() == 4)
    assert spin(5.0, lambda: not live.taken)  # (that reader goes LIVE_OVERLAP after the callback brought one)
    assert received() == 4 and plant.plant.rejected == 1
    send_command()
    assert spin(5.0, lambda: received() == 5)
    spin(0.5)
    assert received() == 5 and plant.plant.rejected == 1
