"""Launch-free harness: the whole graph in one process (one executor) or one OS process per node.

    with EngineGraph(cylinders=4, rpm=3000, processes=False) as g:
        g.run_cycles(5)
        print(g.obs.events)

The same engine without DDS, in this thread (core_engine.run_core, also harness.run_core): the
crank, ECU and plant cores in lockstep, for a question about the cores rather than the graph;
it gives the lockstep graph's events bit for bit, with the plants' default parameters (see
core_engine):

    eng = run_core(cylinders=4, rpm=3000, cycles=5)
    print(eng.events, eng.timing_errors(from_cycle=2))

In-process, every node shares one rclpy Context (its own, with its own domain id)
and one executor (rclpy's EventsExecutor, see nodes.common.make_executor), and the plants are
composed as a plant_container's (plant_container.fan_out: one crank_state subscription and one
per cylinder's command topic for all of them). With processes=True, crank, ECU and every plant
are started as `python -m hvts_ros.nodes.<node> --ros-args ...` (what `ros2 run`
would start) and this process only observes; plants_per_process = n > 1 starts the
plants n to a plant_container process instead (composition: one node per valve, one
process, participant and executor per n valves). Either way close() (also on an
exception inside the with-block) stops every node and process it started.

joint_states=True adds a joint_state_node (sensor_msgs/JointState of the crank and every
valve on joint_states, for Foxglove and PlotJuggler; the node is g.joint_states in process).

record=PATH adds a recorder_node writing a rosbag2 MCAP bag at PATH. The crank
starts with the other nodes and its start gate (start_gate_subscribers) holds t = 0
until the recorder, the observer, the ECU and every plant subscribe to crank_state;
the observer's crank_state reader is made last, once the recorder has subscribed to
every plant's state topic, the event topic and the command topics and the observer
has heard every plant: nothing is published before the recorder is listening. On close the crank, ECU and plants stop first and the
recorder last, after a drain, so the bag holds everything they published.

Transport: node processes are started with Fast DDS's UDP transport only
(FASTDDS_BUILTIN_TRANSPORTS=UDPv4, on loopback; a value already in the environment
wins). With the default shared-memory transport a SIGKILLed process leaves its
shared-memory port locked, and the streams into the process that replaces it
stall for hundreds of milliseconds at a time: a restarted plant then misses command
deadlines and actuates late after joining. The same setting is advised for a graph
started with ros2 run in which plants may be restarted.

The ECU under test (ecu=):
* 'hvts' (default): the project's ecu_node (a process with processes=True);
* a callable ecu(context) -> rclpy Node: your ECU, made in this process with the graph's
  context and spun by the graph's executor (g.ecu is the node);
* a command line (list of str): your ECU as a process, started with the graph's
  ROS_DOMAIN_ID (g.ecu_proc; its stderr in the log_dir as the nodes' own);
* None: no ECU (start one yourself on g.domain_id).
g.kill_ecu() and g.restart_ecu() crash the ECU process and start it again while the engine
runs. An hvts ecu_node started in the place of another takes the start gate the graph gives its own
(g.ecu_start_gate: per cylinder, one reader per plant process with a valve of it, one more
when recorded), `-p start_gate_subscribers:=[...]`, so that it sends nothing before those
readers hear it (docs/reliability.md, "A dead or silent ECU"); restart_ecu gives it to the hvts ECU.
An ECU of your own talks hvts_msgs only: it reads crank_state (CrankState: angle, speed,
stamp), sends SolenoidCommandArray on cyl<N>/solenoid_commands (each SolenoidCommand in it naming
its valve; one message may carry one command) and subscribes to
valve_events (ValveEventArray: a plant process's events of one crank state, each a ValveEvent
naming its valve), where the plants answer (relative names: give your node the
engine namespace, namespace=... or -r __ns:=..., when it is not the root) (a plant joins the clock only
once its event topic has the ECU's subscription too: without it the crank's start gate
holds t = 0 and says so at WARN). The start
gate then counts it as one /crank_state subscriber (not for None), and the lockstep
does not wait for its ecu_reached reports unless ecu_reports=True: in lockstep
the clock then runs as fast as the plants allow, which an ECU in this process keeps up
with (one executor) but an ECU process does not: run that one in realtime mode, or make
it report the stamp of each crank state it has acted on (rosgraph_msgs/Clock).

    class MyEcu(rclpy.node.Node): ...
    with EngineGraph(cylinders=1, ecu=lambda ctx: MyEcu(context=ctx)) as g:
        g.run_cycles(5)
        errors = g.timing_errors(from_cycle=2)         # [(valve, cycle, open, close) deg CA]
        g.set_remote_params('cyl1_intake1/plant_node', fault='stuck_spool')  # fault injection
        g.wait_for(lambda: g.diagnostic('hvts/plant/cyl1_intake1')[0] > 0)

Parameters: params_file (a ROS parameter YAML, e.g. config/engine.yaml) reaches every
node, in process too (as the node's own --params-file argument); what the harness
sets itself (cylinders, rpm, mode, the start gates, plant_params, crank_params,
ecu_params) beats the file: node processes get it in a generated YAML given after
params_file (a later file wins for the same node), in-process nodes as parameter
overrides.

Domain: domain_id, else ROS_DOMAIN_ID from the environment, else 10 + pid % 90.
namespace: the engine namespace (default '/'): crank, ECU, recorder and observer run in
it, each plant in <namespace>/<valve_id> (schema.py), node processes with `-r __ns:=...`
and, outside the root, `-r /clock:=<namespace>/clock` (a node on sim time follows its own
engine's clock); engines in different namespaces share a domain without cross-talk.
exclusive_domain=True (what `hvts bench` uses) first listens for 2 s and refuses a
domain on which this namespace's crank_state already has a publisher (another engine); a
crank_state publisher of another that appears later does not end the run (ERROR once,
stray_cranks; the bench's verdict FAILs), so that a stranger never stops a healthy engine nor
hides what else went wrong (a node process that died is reported as such).

Children: every node process gets PR_SET_PDEATHSIG = SIGTERM (prctl, in its
preexec_fn), so that it ends cleanly, closing its bag, when the process that
started it dies, even by SIGKILL (the kernel sends it when the thread that started the
process ends: create a graph in a thread that lives as long as the graph). handle_signals=True (what `hvts bench` uses)
turns SIGINT and SIGTERM into an Interrupted exception raised from the next
wait_for()/spin_for() step (never from inside a callback); the with-block then
closes the graph as usual. A recorder process that dies during the run is logged
at ERROR once and recorded in recorder_lost (its exit code); the run goes on
(the bag is then cut: `hvts analyze` recovers what it holds). A recorder whose bag cannot be
written on (a full disk: recorder_node._fail), in process or not, is logged at ERROR once with
its reason, which recorder_failure holds.

Memory: the observer keeps the last crank state, plant status and diagnostics per name,
counts of batches and samples (count_samples=False: none, and no subscription to the state
batches, which the plants' statuses count as samples_published), and the events: all of them
by default (tests read them), the newest max_events when given (a long run: n_events still counts them all, and
obs.tally, an analysis.ActuationTally, holds every valve's actuations per cycle and the worst
timing error, which the bench judges by when there is no bag or it is cut). event_sink, when
given, is called with each event as it arrives (the bench without a bag writes events.csv
with it, analysis.EventStream), so that a run of any length is observed in bounded memory.
The observer's readers of the events, crank states and rail batches are nodes.common.TakenReaders:
what they hold is taken whenever `obs` is read and every OBSERVER_TAKE_PERIOD, in the order it
was received; the plant statuses are a callback each (which takes the rest first).

Each process's stderr (its ROS log) goes to a file in log_dir (a pipe that
nobody reads would block a chatty node once full); the tail is shown when a
process dies unexpectedly. log_dir=None: a temporary folder, removed on close (kept with
HVTS_KEEP_LOGS=1); log_dir=PATH: that folder, kept, which also holds rcl's log file of this
process (ROS_LOG_DIR: the in-process nodes' log). console_logs: None (default) the
in-process nodes log on stderr as rclpy does, node processes into their files only; False
nothing on stderr (--disable-stdout-logs: what `hvts bench` does unless --verbose); True
node processes' logs on stderr too (copied from a pipe by a thread).
"""
from __future__ import annotations

import math
import os
import signal
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from .analysis import ActuationTally
from .core_engine import run_core, timing_errors  # noqa: F401 (run_core: the engine without DDS)
from .dds import default_domain_id  # noqa: F401 (the harness's readers take it from here too)
from .engine import parse_valve_id, valve_ids
from .cdr import peek_valve_state
from .schema import (CRANK_STATE_TOPIC, DIAGNOSTICS_TOPIC, PLANT_NODE, PLANT_STATUS_TOPIC, VALVE_EVENTS_TOPIC,
                     command_topic, diagnostic_name, engine_namespace, engine_topic, plant_namespace,
                     rail_state_topic, state_topic)
from .wire import status_entries
from .model.params import ParameterError
from .nodes.common import RELIABLE, RawInput, TakenReaders, make_executor, steady_clock
from .procs import die_with_parent
from .procs import stop as stop_procs


# In real time with node processes, the recorder process and (in `hvts bench`) the bench's own
# process, the observer, run this much nicer than the nodes that keep deadlines (the crank,
# the plants, the ECU): they only buffer (their readers keep 1000 messages per topic) and
# count, so when the CPU is short they wait instead of the engine.
OBSERVER_NICENESS = 10
OBSERVER_TAKE_PERIOD = 0.05  # [s] of wall time between two takes of the observer's readers
OBSERVER_LOOK_PERIOD = 0.002  # [s] of wall time: a read of obs takes the readers if they were taken longer ago
# [s] of wall time between the checks of wait_for for node processes that ended (a poll of each
# process: once per message taken in, it cost the observer more than the message)
PROCESS_CHECK_PERIOD = 0.05
# [s] of wall time wait_for waits for a callback before it looks at its condition again: every
# callback (each message of a lockstep run) and the observer's take timer (OBSERVER_TAKE_PERIOD)
# wake it at once; a real-time run's waits otherwise woke it 100 times a second, each with a take
# of every reader of the observer
WAIT_SPIN_TIMEOUT = 0.05
# [s] of wall time a graph of node processes may take to come up: on a fresh virtualenv each
# process compiles the numba kernels it uses before its first message, several processes at once
STARTUP_TIMEOUT = 240.0


class Interrupted(Exception):
    """SIGINT or SIGTERM reached a graph created with handle_signals=True."""

    def __init__(self, signum):
        super().__init__(f'stopped by {signal.Signals(signum).name}')
        self.signum = signum


class DomainBusy(RuntimeError):
    """Another engine publishes crank_state in this engine namespace on the domain."""


def _tee(pipe, log):
    """Copy a node process's stderr into its log file and onto this process's stderr, line by
    line, until the process closes it."""
    with pipe, log:
        for line in iter(pipe.readline, b''):
            log.write(line)
            log.flush()
            try:
                sys.stderr.buffer.write(line)
                sys.stderr.flush()
            except (OSError, ValueError, AttributeError):
                pass


def _valve_ids(cylinders, valves_per_cylinder) -> list[str]:
    """The engine's valve ids, its cylinders and valves per cylinder checked by their spec first."""
    from .parameters import CYLINDERS, VALVES_PER_CYLINDER
    return valve_ids(CYLINDERS.check(cylinders), VALVES_PER_CYLINDER.check(valves_per_cylinder))


@dataclass
class Observed:
    events: list = field(default_factory=list)  # a deque(maxlen=max_events) when bounded
    n_events: int = 0  # every event heard, kept or not
    status: dict = field(default_factory=dict)
    crank: object = None
    batches: dict = field(default_factory=dict)
    samples: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)  # status name -> last DiagnosticStatus
    rail_min_pressure: dict = field(default_factory=dict)  # rail id -> lowest rail pressure heard [Pa]
    # valve id -> (largest lag of its status behind the newest crank state heard [s of sim time],
    # the crank time then [s]): how far the plant fell behind the clock during the run
    max_lag: dict = field(default_factory=dict)
    # actuations per valve and cycle and the worst timing error of every event heard (bounded)
    tally: ActuationTally = field(default_factory=ActuationTally)


class EngineGraph:
    @classmethod
    def check_arguments(cls, cylinders=4, valves_per_cylinder=4, namespace='/', rail='none', rail_params=None,
                        processes=False, plants_per_process=1, params_file=None):
        """ParameterError for the arguments an EngineGraph with them would refuse (the valves,
        the namespace, the supply rails and the hosting, the params file's rail section),
        before anything starts: a caller can check them before it changes anything."""
        g = cls.__new__(cls)
        g.ids = _valve_ids(cylinders, valves_per_cylinder)
        g.namespace = engine_namespace(namespace)
        g._rails(rail, rail_params, processes, plants_per_process, params_file)
        g._check_plants_per_process(plants_per_process)

    def _check_plants_per_process(self, plants_per_process):
        if not (isinstance(plants_per_process, int) and 1 <= plants_per_process <= len(self.ids)):
            raise ParameterError('plants_per_process', plants_per_process,
                                 f'an integer in [1, {len(self.ids)}]')

    def __init__(self, cylinders=4, valves_per_cylinder=4, rpm=3000.0, mode='lockstep',
                 processes=False, domain_id=None, plant_params=None, tick_period=0.005,
                 real_time_factor=1.0, keep_samples=False, params_file=None, record=None,
                 crank_params=None, ecu_params=None, plants_per_process=1, handle_signals=False,
                 recorder_params=None, max_events=None, ecu='hvts', ecu_reports=None, joint_states=False,
                 exclusive_domain=False, namespace='/', rail='none', rail_params=None, gas_load=None,
                 event_sink=None, log_dir=None, console_logs=None, count_samples=True):
        self._closed = False
        self.ids = _valve_ids(cylinders, valves_per_cylinder)
        self.namespace = ns = engine_namespace(namespace)
        self.rails = self._rails(rail, rail_params, processes, plants_per_process, params_file)
        self.processes = processes
        self._check_plants_per_process(plants_per_process)
        self.plants_per_process = plants_per_process
        self.procs: list[subprocess.Popen] = []
        # stderr of each node process: a temporary folder removed on close unless HVTS_KEEP_LOGS,
        # or log_dir, kept
        self.keep_log_dir = log_dir is not None
        self.log_dir = None
        if log_dir is not None:
            os.makedirs(log_dir, exist_ok=True)
            self.log_dir = str(log_dir)
        self.nodes = []
        self._obs = Observed()
        # the observer's readers (_observer), a take under way, the wall time of the last [s, monotonic]
        self._taken, self._taking, self._taken_at = None, False, -math.inf
        if max_events is not None:  # a long run: the newest events only (the bag or event_sink has them all)
            from collections import deque
            self._obs.events = deque(maxlen=max_events)
        self.event_sink = event_sink  # called with each ValveEvent as it arrives (None: no one)
        self.keep_samples = keep_samples
        self.count_samples = count_samples or keep_samples
        self._last_process_check = 0.0
        self.recorder_lost = None  # exit code of a recorder process that died during the run
        self.killed_at_stop: list[str] = []  # node processes SIGKILLed at the close: no stop on SIGINT
        self.recorder_failure = None  # why the recorder stopped writing its bag (a full disk), if it said
        self.exclusive_domain = exclusive_domain
        self._stop_signal = None
        self._old_handlers = {}
        self._last_domain_check = 0.0
        self.stray_cranks = 0  # most crank_state publishers of others seen at once during the run
        if handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        self.domain_id = domain_id if domain_id is not None else default_domain_id()
        from .dds import use_profiles
        use_profiles()  # this process's participants (before its first), and every node process's
        self.ctx = Context()
        ros_args = []
        if log_dir is not None:  # rcl's log file of this process (its in-process nodes) there too
            os.environ['ROS_LOG_DIR'] = self.log_dir
        self.console_logs = console_logs
        if console_logs is False:
            ros_args = ['--ros-args', '--disable-stdout-logs']
        rclpy.init(context=self.ctx, domain_id=self.domain_id, args=ros_args or None)
        self.executor = make_executor(self.ctx)
        self.record = str(record) if record else None
        if not (ecu in ('hvts', None) or callable(ecu) or
                (isinstance(ecu, (list, tuple)) and ecu and all(isinstance(a, str) for a in ecu))):
            raise ParameterError('ecu', ecu, "'hvts', None, a callable(context) -> Node or a command "
                                 'line (list of str)')
        self.ecu, self.ecu_proc = None, None
        # subscribers of crank_state: every plant node (a plant_container, and the plants in this
        # process, subscribe once for their plants), the ECU, the observer, the recorder
        groups = self._plant_groups(processes, plants_per_process)
        plant_subs = len(groups)
        crank_p = {'engine_speed_rpm': float(rpm), 'mode': mode, 'tick_period': float(tick_period),
                   'lockstep_plants': len(self.ids), 'real_time_factor': float(real_time_factor),
                   'start_gate_subscribers': plant_subs + 1 + (ecu is not None) + bool(record) + bool(joint_states),
                   'lockstep_ecu': bool(ecu == 'hvts' if ecu_reports is None else ecu_reports)}
        crank_p.update(crank_params or {})
        # the ECU follows the rails' pressure (RailState) for its feed-forward
        # no command before its plants listen: each cylinder's plant processes and the recorder (the
        # start gate to give an ECU started in the place of another as well: ecu_start_gate)
        self.ecu_start_gate = [n + bool(record) for n in self._command_readers(groups)]
        ecu_p = {'cylinders': cylinders, 'valves_per_cylinder': valves_per_cylinder, 'rail_ids': list(self.rails),
                 'start_gate_subscribers': self.ecu_start_gate}
        # and the plants' gas load (its cylinder.<name> too) for its feed-forward
        ecu_p.update({} if gas_load is None else {'gas_load': gas_load})
        ecu_p.update({k: v for k, v in (plant_params or {}).items() if k.startswith('cylinder.')})
        ecu_p.update(ecu_params or {})
        # a plant joins the clock only once the observer (counting samples) and the recorder hear it
        # and its events the observer (always), the ECU and the recorder
        plant_p = dict({'start_gate_subscribers': int(self.count_samples) + bool(record),
                        'start_gate_event_subscribers': 1 + (ecu is not None) + bool(record),
                        # in real time the crank needs no per-tick handshake: 10 Hz statuses
                        # (the lag check's resolution, against its 0.25 s limit)
                        'status_period': 0.0 if mode == 'lockstep' else 0.1, 'cylinders': cylinders},
                       # gas_load None: as the params file (or the plant's default, none) has it
                       **({} if gas_load is None else {'gas_load': gas_load}), **(plant_params or {}))
        self.plant_p, self.params_file = plant_p, params_file
        rec_p = dict({'bag_path': self.record}, **(recorder_params or {}))
        self.recorder = None
        self.recorder_proc = None
        self.joint_states = None
        js_p = {'cylinders': cylinders, 'valves_per_cylinder': valves_per_cylinder}
        self.recorded_topics = ({state_topic(v, ns) for v in self.ids} | {engine_topic(ns, VALVE_EVENTS_TOPIC)}
                                | (set(self._command_topics()) if ecu is not None else set())
                                | {rail_state_topic(r, ns) for r in self.rails})
        try:
            self._observer()
            if exclusive_domain:
                self._check_domain_free(wait=2.0, starting=True)  # (discovery of a multi-process engine: 0.4-1.5 s)
            if ecu is not None and ecu != 'hvts':
                self._user_ecu(ecu)
            self._ecu_p = ecu_p  # (restart_ecu)
            if processes:
                if ecu == 'hvts':
                    self._spawn('ecu_node', ecu_p, params_file)
                # the crank with the others: its start gate waits for the observer's crank_state
                # reader (_observe_crank), made below once the graph is there
                self._spawn('crank_node', crank_p, params_file)
                if plants_per_process == 1:
                    for vid in self.ids:
                        self._spawn_plant(vid)
                else:  # composition: plant_container processes of plants_per_process valves each
                    for group in groups:
                        p = self._spawn('plant_container', dict(plant_p, valve_ids=group,
                                                                **self._rail_node_params(group)), params_file)
                        p.hvts_valves = group
                if record:
                    self.recorder_proc = self._spawn('recorder_node', rec_p, params_file,
                                                     niceness=OBSERVER_NICENESS if mode == 'realtime' else 0)
                    self._wait_all(lambda: sorted(t for t in self.recorded_topics
                                                  if self.observer.count_subscribers(t) < self._readers(t)),
                                   'the recorder reads no')
                # the observer must see every plant before the clock starts
                self._wait_all(lambda: [s.topic_name for s in self.state_subs if not s.get_publisher_count()],
                               'no plant publishes')
                if joint_states:
                    self._spawn('joint_state_node', js_p, params_file)
                self._observe_crank()
                self._wait_all(lambda: [v for v in self.ids if v not in self.obs.status], 'no plant status from')
            else:
                from .nodes.crank_node import CrankNode
                from .nodes.ecu_node import EcuNode
                from .nodes.common import PlantReports
                from .nodes.plant_node import PlantNode
                from .model.valve import BankPool
                cli = self._ros_args(params_file) or None
                pool = BankPool()  # the valves of this process integrated together, as in plant_container
                rail = self._in_process_rail(params_file)
                reports = PlantReports(len(self.ids))  # this process's plants: one event array and status a tick
                self.plants = [PlantNode(valve_id=vid, context=self.ctx, namespace=plant_namespace(vid, ns),
                                         cli_args=cli, reports=reports, fanout=True,
                                         parameter_overrides=_params(dict(plant_p, valve_id=vid)),
                                         bank_for=lambda dt: pool if rail is None else rail.bank_for(dt))
                               for vid in self.ids]
                # composed as in a plant_container: one crank subscription, one per cylinder's commands
                from rclpy.node import Node
                from .nodes.plant_container import fan_out
                self.plant_host = Node('plant_container', context=self.ctx, namespace=ns, start_parameter_services=False)
                fan_out(self.plant_host, self.plants, reports)
                for n in (*self.plants, self.plant_host):
                    self._add(n)
                if ecu == 'hvts':
                    self.ecu = EcuNode(context=self.ctx, namespace=ns, cli_args=cli,
                                       parameter_overrides=_params(ecu_p))
                    self._add(self.ecu)
                if record:
                    from .nodes.recorder_node import RecorderNode
                    self.recorder = RecorderNode(context=self.ctx, namespace=ns, cli_args=cli,
                                                 parameter_overrides=_params(rec_p))
                    self._add(self.recorder)
                    self.wait_for(lambda: self._recorder_failed() or
                                  self.recorded_topics <= self.recorder.subscribed_topics()
                                  and all(s.get_publisher_count() > 0 for s in self.recorder.subs.values()
                                          if s is not None), timeout=60.0)
                if joint_states:
                    from .nodes.joint_state_node import JointStateNode
                    self.joint_states = JointStateNode(context=self.ctx, namespace=self.namespace, cli_args=cli,
                                                       parameter_overrides=_params(js_p))
                    self._add(self.joint_states)
                self._observe_crank()
                self.crank = CrankNode(context=self.ctx, namespace=ns, cli_args=cli,
                                       parameter_overrides=_params(crank_p))
                self._add(self.crank)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------
    RAIL_CHOICES = ('none', 'engine', 'process')

    def _rails(self, rail, rail_params, processes, plants_per_process, params_file) -> dict:
        """rail id -> the valves it feeds. 'none': every valve its own regulated supply (the
        paper's); 'engine': one rail for every valve; 'process': one rail per plant process (a
        plant_container's valves, e.g. a bank of cylinders). A rail's valves are one ODE, so
        they must share a process. The rail's parameters: the params file's plant_container
        sections (rail: {name: value} or rail.name), then rail_params."""
        if rail not in self.RAIL_CHOICES:
            raise ParameterError('rail', rail, ' or '.join(repr(c) for c in self.RAIL_CHOICES))
        from .model.params import RailParams
        from .params_file import load_ros_params_yaml
        values = {}
        if params_file:
            sect = load_ros_params_yaml(params_file, 'plant_container',
                                        engine_topic(self.namespace, 'plant_container'))
            nested = sect.get('rail', {})
            values.update(nested if isinstance(nested, dict) else {})
            values.update({k[5:]: v for k, v in sect.items() if k.startswith('rail.')})
        values.update(rail_params or {})
        self.rail_params = RailParams.from_mapping(values)
        if rail == 'none':
            return {}
        if processes and plants_per_process == 1:
            raise ParameterError('rail', rail, "'none' with one process per plant", 'the valves of a rail '
                                 'are one ODE and share a process: host them in plant containers '
                                 '(plants_per_process > 1)')
        if rail == 'engine' and processes and plants_per_process < len(self.ids):
            raise ParameterError('rail', rail, f"'engine' with every valve in one process (plants_per_process "
                                 f">= {len(self.ids)}), or 'process' (one rail per plant container)")
        from .model.equations import NB
        if (rail == 'engine' or not processes) and len(self.ids) > NB:
            raise ParameterError('rail', rail, f"'process' (with plant containers of at most {NB} valves) or 'none' "
                                 f'for {len(self.ids)} valves', f'one rail integrates at most {NB} valves')
        if rail == 'engine' or not processes:
            return {'rail': list(self.ids)}
        return {f'rail{k + 1}': group for k, group in enumerate(self._plant_groups(processes, plants_per_process))}

    def _rail_node_params(self, group) -> dict:
        """rail_id and rail.<name> parameters of the plant_container hosting `group`."""
        import dataclasses
        for rail_id, ids in self.rails.items():
            if ids == list(group):
                return dict({'rail_id': rail_id}, **{f'rail.{k}': v for k, v in
                                                     dataclasses.asdict(self.rail_params).items()})
        return {}

    def _in_process_rail(self, params_file):
        """The RailCore of the in-process plants (None without a rail), its samples published by
        a node of the engine namespace after each step."""
        if not self.rails:
            return None
        from rclpy.node import Node
        from .nodes.rail import RailPublisher
        from .rail import RailCore
        (rail_id, ids), = self.rails.items()
        core = RailCore(rail_id, self.rail_params, valve_ids=list(ids))
        node = Node('rail', context=self.ctx, namespace=self.namespace)
        self._add(node)
        self.rail_publisher = RailPublisher(node, core)
        core.on_step = self.rail_publisher.publish
        self.rail = core
        return core

    def _add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)

    def _ros_args(self, params_file=None) -> list:
        """--ros-args of a node of this graph: the params file, and outside the root the remap of
        /clock (which a node on sim time subscribes to) to this engine's clock."""
        args = ['--params-file', str(params_file)] if params_file else []
        if self.namespace != '/':
            args += ['-r', f'/clock:={engine_topic(self.namespace, "clock")}']
        return ['--ros-args', *args] if args else []

    def _readers(self, topic: str) -> int:
        """The subscriptions of a recorded topic once the recorder has its own: the recorder's and,
        but for a state topic the observer does not take (count_samples False), the observer's."""
        states = {state_topic(v, self.namespace) for v in self.ids}
        return 1 + (self.count_samples or topic not in states)

    def _command_topics(self) -> list:
        """The command topics of the graph's cylinders (absolute)."""
        return sorted({engine_topic(self.namespace, command_topic(v)) for v in self.ids})

    def _observer(self):
        from hvts_msgs.msg import CrankState, PlantStatus, RailState, ValveEventArray, ValveState
        from .cdr import RawReader
        from .nodes.common import event_input
        # in the engine namespace: the relative names are this engine's
        n = self.observer = rclpy.create_node('hvts_harness', namespace=self.namespace, context=self.ctx)
        # raw takes, read by cdr.RawReader (the fields by their names, header.stamp too):
        # rclpy's typed take costs about 20 us more a message, the observer's CPU that the
        # plants need in real time
        # (a malformed message is refused, counted and logged: RawInput)
        read_status, read_crank, read_rail = (RawInput(n, RawReader(t), t.__name__) for t in (
            PlantStatus, CrankState, RailState))
        read_events = event_input(n, 'ValveEventArray')
        # the events, crank states and rail batches taken in the order they came
        # (nodes.common.TakenReaders) whenever obs is read and every OBSERVER_TAKE_PERIOD, not one
        # wake-up each (some 800 a second); a plant status (10 a second a process in real time) is
        # a callback, which takes them first (its lag counts from the newest crank state), so that
        # a wait_for sees each status
        self._taken = taken = TakenReaders(n)
        taken.add(ValveEventArray, VALVE_EVENTS_TOPIC, RELIABLE, read_events.to(self._on_events))

        def on_status(raw):
            self._take_observed()
            m = read_status(raw)
            if m is not None:
                self._on_status(m)
        n.create_subscription(PlantStatus, PLANT_STATUS_TOPIC, on_status, RELIABLE, raw=True)
        self._read_crank = read_crank  # (its reader comes last: _observe_crank)
        n.create_timer(OBSERVER_TAKE_PERIOD, self._take_observed, clock=steady_clock())
        from diagnostic_msgs.msg import DiagnosticArray
        n.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, 100)
        # the samples are counted from the serialized batches, unless kept (keep_samples): a
        # deserialized batch costs the observer's CPU that the plants need in real time; none
        # with count_samples False (the plants' own counts are in their statuses)
        self._peek_state = RawInput(n, peek_valve_state, 'ValveState')
        self.state_subs = [n.create_subscription(ValveState, state_topic(vid, self.namespace),
                                                 self._on_state if self.keep_samples else self._on_raw_state,
                                                 RELIABLE, raw=not self.keep_samples)
                           for vid in (self.ids if self.count_samples else ())]
        for rail_id in self.rails:
            taken.add(RailState, rail_state_topic(rail_id), RELIABLE,
                      read_rail.to(self._on_rail))
        self._add(n)

    def _plant_groups(self, processes: bool, plants_per_process: int) -> list[list[str]]:
        """The valves of each plant process, in the order they start: every valve in this process
        (processes False), else plants_per_process to a process (1: a lone plant_node each)."""
        n = plants_per_process if processes else len(self.ids)
        return [self.ids[i:i + n] for i in range(0, len(self.ids), n)]

    def _command_readers(self, groups: list[list[str]]) -> list[int]:
        """Per cylinder (cyl1 first), the subscriptions its plants make on its command topic at
        least: one per plant process (groups: _plant_groups) with a valve of it (a plant_container,
        and this process's plants, subscribe once for theirs; each once more, later, for the ECU's
        command history)."""
        hosts: dict = {}
        for k, group in enumerate(groups):
            for vid in group:
                hosts.setdefault(parse_valve_id(vid)[0], set()).add(k)
        return [len(hosts.get(c, ())) for c in range(1, max(hosts, default=0) + 1)]

    def _observe_crank(self):
        """The observer's crank_state reader, made once everything else of the graph is there: the
        crank's start gate counts it among the subscribers it waits for, so a crank process started
        with the other nodes (its start-up overlapping theirs) holds t = 0 until the recorder reads
        every recorded topic and the observer has seen every plant."""
        from hvts_msgs.msg import CrankState
        self._taken.add(CrankState, CRANK_STATE_TOPIC, RELIABLE,
                        self._read_crank.to(lambda m: setattr(self._obs, 'crank', m)))

    @property
    def obs(self) -> Observed:
        """What the observer has heard: what its readers hold is taken first unless they were
        taken less than OBSERVER_LOOK_PERIOD ago (a wait_for looks after every callback: in
        lockstep some 10 000 times a second), and every OBSERVER_TAKE_PERIOD meanwhile."""
        if time.monotonic() - self._taken_at >= OBSERVER_LOOK_PERIOD:
            self._take_observed()
        return self._obs

    def _take_observed(self):
        """What the observer's TakenReaders hold, to its callbacks in the order it was received
        (not again from within one of them)."""
        taken = self._taken
        if taken is None or self._taking:
            return
        self._taking, self._taken_at = True, time.monotonic()
        try:
            for _, on_message, raw in taken.take():
                on_message(raw)
        finally:
            self._taking = False

    def _on_rail(self, m):
        if m.rail_pressure:
            low = min(m.rail_pressure)
            self._obs.rail_min_pressure[m.rail_id] = min(low, self._obs.rail_min_pressure.get(m.rail_id, low))

    def _on_signal(self, signum, frame):
        if self._stop_signal is None:
            self._stop_signal = signum

    def check_interrupt(self):
        """Interrupted if SIGINT or SIGTERM reached the graph (handle_signals), closed or not."""
        if self._stop_signal is not None:
            raise Interrupted(self._stop_signal)

    def _check_domain_free(self, wait=0.0, starting=False):
        """Raise DomainBusy if this namespace's crank_state has a publisher not of this graph at the
        start (starting); later, while the engine runs, a stranger's crank_state publisher does
        not end the run (a stray participant never stops a healthy engine): it is logged at ERROR
        once and counted in stray_cranks, and the bench's verdict FAILs for it."""
        end = time.monotonic() + wait
        while True:
            mine = int(getattr(self, 'crank', None) is not None) + sum(
                1 for p in self.procs if p.hvts_exe == 'crank_node' and not p.hvts_ended)
            topic = engine_topic(self.namespace, CRANK_STATE_TOPIC)
            n = self.observer.count_publishers(topic)
            if n > mine and starting:
                raise DomainBusy(f'ROS domain {self.domain_id} already runs an engine in namespace {self.namespace} '
                                 f'({n - mine} other {topic} publisher(s)): choose another --namespace, '
                                 '--domain-id or ROS_DOMAIN_ID')
            if n - mine > self.stray_cranks:
                if not self.stray_cranks:
                    print(f'[harness] ERROR: {n - mine} other {topic} publisher(s) appeared on ROS domain '
                          f'{self.domain_id} at sim time {self.sim_time():.3f} s (another engine, or a stray '
                          'participant): the run goes on, its verdict FAILs', file=sys.stderr, flush=True)
                self.stray_cranks = n - mine
            if time.monotonic() >= end:
                return
            self.executor.spin_once(timeout_sec=0.02)
            self.check_interrupt()

    def _user_ecu(self, ecu):
        if callable(ecu):
            self.ecu = ecu(self.ctx)
            self._add(self.ecu)
            return
        self._start_ecu_command(ecu)
        # commands published before the plants matched the ECU's writer would be lost: wait
        # until it publishes on a command topic (as this graph's participant sees it; an ECU of
        # your own may command some of the valves only)
        topics = self._command_topics()
        self.wait_for(lambda: any(self.observer.count_publishers(t) > 0 for t in topics), timeout=STARTUP_TIMEOUT,
                      what='your ECU publishes on no command topic ' + ', '.join(topics))

    def _start_ecu_command(self, cmd):
        """Start the ECU command line cmd as a node process (g.ecu_proc) of this graph."""
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain_id))
        env.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
        self.log_dir = self.log_dir or tempfile.mkdtemp(prefix='hvts_logs_')
        log = open(os.path.join(self.log_dir, f'ecu_command.{len(self.procs)}.log'), 'wb')
        p = subprocess.Popen(list(cmd), env=env, process_group=0, stdout=subprocess.DEVNULL, stderr=log,
                             preexec_fn=die_with_parent(os.getpid()))
        log.close()
        p.hvts_log, p.hvts_exe, p.hvts_ns, p.hvts_valves, p.hvts_ended = log.name, 'ecu_command', None, [], False
        p.hvts_cmd = list(cmd)
        self.procs.append(p)
        self.ecu_proc = p
        return p

    def timing_errors(self, from_cycle=2, valve=None):
        """(valve, cycle, opening error, closing error) [deg CA] of every observed event from
        cycle from_cycle on (actual - commanded crank angle at the timing threshold)."""
        return timing_errors(self.obs.events, from_cycle, valve)

    def set_remote_params(self, node_name, timeout=30.0, **values):
        """Set parameters of a node in any process through its parameter service (e.g. a
        plant's fault: set_remote_params('cyl1_intake1/plant_node', fault='stuck_spool'); a
        relative node name is this engine's, as the observer resolves it); returns the
        SetParametersResult list."""
        from rclpy.parameter_client import AsyncParameterClient
        client = AsyncParameterClient(self.observer, node_name)
        if not client.wait_for_services(timeout_sec=timeout):
            raise TimeoutError(f'no parameter service for {node_name} within {timeout} s')
        fut = client.set_parameters(_params(values))
        self.wait_for(fut.done, timeout=timeout)
        return list(fut.result().results)

    def _on_events(self, m):
        for e in m.events:
            self._on_event(e)

    def _on_event(self, m):
        self._obs.n_events += 1
        self._obs.events.append(m)
        self._obs.tally.add_event(m)
        if self.event_sink is not None:
            self.event_sink(m)

    def _on_diag(self, arr):
        for st in arr.status:
            self._obs.diagnostics[st.name] = st

    def diagnostic(self, name):
        """(level int, message, {key: value}) of the last /diagnostics status `name` of this engine
        (e.g. 'hvts/ecu': outside the root the nodes prefix it with the namespace), or None."""
        st = self.obs.diagnostics.get(diagnostic_name(self.namespace, name))
        if st is None:
            return None
        lvl = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
        return lvl, st.message, {kv.key: kv.value for kv in st.values}

    def _on_status(self, msg):
        """Each plant's newest status (PlantStatusData: one entry of a process's PlantStatus), and
        its lag behind the newest crank state heard (kept at its largest per valve: a plant that
        fell behind and caught up again shows here)."""
        c = self._obs.crank
        now = None if c is None else c.header.stamp.sec + c.header.stamp.nanosec * 1e-9
        for m in status_entries(msg):
            self._obs.status[m.valve_id] = m
            if now is not None:
                lag = now - m.sim_time
                if lag > self._obs.max_lag.get(m.valve_id, (0.0, 0.0))[0]:
                    self._obs.max_lag[m.valve_id] = (lag, now)

    def _on_raw_state(self, raw: bytes):
        head = self._peek_state(raw)
        if head is not None:
            self._count_batch(head[0], head[2])

    def _count_batch(self, vid: str, n: int):
        self._obs.batches[vid] = self._obs.batches.get(vid, 0) + 1
        self._obs.samples[vid] = self._obs.samples.get(vid, 0) + n

    def _on_state(self, m):
        self._count_batch(m.valve_id, len(m.time))
        if self.keep_samples:
            self._obs.__dict__.setdefault('lift', {}).setdefault(m.valve_id, []).extend(m.lift)

    def _recorder_failed(self):
        if self.recorder.errors:
            raise RuntimeError(f'recorder cannot record: {self.recorder.errors}')
        return False

    def interrupt(self, proc, sig=signal.SIGINT, timeout=30.0) -> int:
        """Send `sig` to one node process on purpose and wait for it; returns its exit code."""
        proc.hvts_ended = True
        os.killpg(proc.pid, sig)
        return proc.wait(timeout=timeout)

    def plant_process(self, vid):
        """The live OS process of plant `vid` (processes=True; with plants_per_process > 1, the
        plant_container that hosts it)."""
        live = [p for p in self.procs if p.hvts_exe in ('plant_node', 'plant_container')
                and vid in p.hvts_valves and not p.hvts_ended]
        if not live:
            raise KeyError(f'no running plant process for {vid!r}')
        return live[-1]

    def kill_plant(self, vid):
        """SIGKILL one plant process (a crash: no clean-up, nothing flushed)."""
        return self.interrupt(self.plant_process(vid), signal.SIGKILL)

    def restart_plant(self, vid):
        """Start plant `vid` again; it joins the running clock at rest."""
        if self.plants_per_process != 1:
            raise ValueError(f'restart_plant needs plants_per_process = 1 (now {self.plants_per_process})')
        return self._spawn_plant(vid)

    def ecu_process(self):
        """The live OS process of the ECU (processes=True with the hvts ECU, or ecu= a command line)."""
        live = [p for p in self.procs if p.hvts_exe in ('ecu_node', 'ecu_command') and not p.hvts_ended
                and p.poll() is None and not self._closed]
        if not live:
            raise KeyError('no running ECU process')
        return live[-1]

    def kill_ecu(self):
        """SIGKILL the ECU process (a crash: nothing sent after it, no clean-up)."""
        return self.interrupt(self.ecu_process(), signal.SIGKILL)

    def restart_ecu(self):
        """Start the ECU process again while the engine runs (after kill_ecu): the hvts ecu_node
        with the graph's parameters, its start gate (ecu_start_gate) among them, or the ecu= command
        line as given (an hvts ecu_node in it takes `-p start_gate_subscribers:=<ecu_start_gate>`).
        It takes the valves over with a later ecu_epoch once its process is up and its plants hear
        it (benchmarks/bench_ecu_restart.py measures how long; docs/reliability.md)."""
        if self._closed:
            raise ValueError('restart_ecu on a closed graph')
        old = [p for p in self.procs if p.hvts_exe in ('ecu_node', 'ecu_command')]
        if not old:
            raise ValueError('restart_ecu needs an ECU process (processes=True with the hvts ECU, or ecu= a command '
                             'line)')
        if any(p.poll() is None for p in old):
            raise ValueError('the ECU process still runs: kill_ecu (or interrupt) it first')
        for p in old:
            p.hvts_ended = True  # (one that died on its own: replaced on purpose now)
        if old[-1].hvts_exe == 'ecu_command':
            return self._start_ecu_command(old[-1].hvts_cmd)
        return self._spawn('ecu_node', self._ecu_p, self.params_file)

    def _spawn_plant(self, vid):
        return self._spawn('plant_node', dict(self.plant_p, valve_id=vid), self.params_file, vid=vid)

    def _spawn(self, exe, params, params_file=None, vid=None, niceness=0):
        """Start node exe as a process; vid: a lone plant's valve id (its node namespace is
        <engine>/<vid>; every other node runs in the engine namespace); niceness: added to the
        process's nice value (a lower CPU priority)."""
        ns = vid
        node_ns = plant_namespace(vid, self.namespace) if vid else self.namespace
        cmd = [sys.executable, '-m', f'hvts_ros.nodes.{exe}', *(self._ros_args(params_file) or ['--ros-args'])]
        if self.log_dir is None:
            self.log_dir = tempfile.mkdtemp(prefix='hvts_logs_')
        # the harness's own values in a YAML after params_file: for one node a later file
        # wins, while -p (a /** entry) would lose to the file's node entries
        key = f'{node_ns}/{PLANT_NODE}' if vid else f'/**/{exe}'
        sections = {key: {'ros__parameters': dict(params)}}
        if exe == 'plant_container':  # valve_ids for the container, the rest for its plants
            rest = {k: v for k, v in params.items() if k != 'valve_ids'}
            own = {k: v for k, v in params.items() if k == 'valve_ids' or k.startswith('rail')}
            rest = {k: v for k, v in params.items() if k not in own}
            sections = {'/**/plant_container': {'ros__parameters': own},
                        '/**/plant_node': {'ros__parameters': rest}}
        gen = os.path.join(self.log_dir, f'{ns or exe}.{len(self.procs)}.params.yaml')
        import yaml
        with open(gen, 'w') as f:
            yaml.safe_dump(sections, f)
        cmd += ['--params-file', gen]
        if self.keep_log_dir:  # (its stderr file beside is its log: no second one from rcl, ROS_LOG_DIR)
            cmd += ['--disable-external-lib-logs']
        if node_ns != '/':
            cmd += ['-r', f'__ns:={node_ns}']
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain_id))
        env.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
        log = open(os.path.join(self.log_dir, f'{ns or exe}.{len(self.procs)}.log'), 'wb')
        # a process group of its own (a terminal's Ctrl-C reaches the harness, which stops the
        # nodes in order), in the harness's session: the kernel's autogroup scheduling weighs
        # one session against another, so only inside one session do the nodes' nice values
        # (the crank's -10, niceness below) rank them
        p = subprocess.Popen(cmd, env=env, process_group=0, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE if self.console_logs else log,
                             preexec_fn=die_with_parent(os.getpid(), niceness))
        if self.console_logs:  # its log into the file and onto this process's stderr
            threading.Thread(target=_tee, args=(p.stderr, log), daemon=True).start()
        else:
            log.close()  # the child has its own copy
        p.hvts_log = log.name
        p.hvts_exe = exe
        p.hvts_ns = ns
        p.hvts_valves = [ns] if exe == 'plant_node' else []
        p.hvts_ended = False  # set when the harness ends it on purpose
        self.procs.append(p)
        return p

    # ------------------------------------------------------------------
    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
            self.check_interrupt()

    def _check_recorder(self):
        """recorder_failure from an in-process recorder whose bag could not be written on, or from
        what a recorder process said before it ended (its log); logged once."""
        if self.recorder_failure is not None:
            return
        if self.recorder is not None and self.recorder.failure is not None:
            self.recorder_failure = self.recorder.failure
        elif self.recorder_proc is not None and self.recorder_proc.poll() is not None:
            from .nodes.recorder_node import FAILURE_PREFIX
            said = [line[len(FAILURE_PREFIX):] for line in self.log_tail(self.recorder_proc, 20000).splitlines()
                    if line.startswith(FAILURE_PREFIX)]
            self.recorder_failure = said[-1] if said else None
        if self.recorder_failure is not None:
            print(f'[harness] ERROR: recorder_node: {self.recorder_failure}', file=sys.stderr, flush=True)

    def _check_processes(self):
        if self.recorder is not None and self.recorder.failure is not None:
            self._check_recorder()
        for p in self.procs:
            if not p.hvts_ended and p.poll() is not None:
                if p is self.recorder_proc:
                    # the bag is cut, the engine is not: go on, and say so once, with the recorder's reason
                    p.hvts_ended = True
                    self.recorder_lost = p.returncode
                    print(f'[harness] ERROR: recorder_node exited with {p.returncode} at sim time '
                          f'{self.sim_time():.3f} s: the bag {self.record} is cut there (hvts analyze '
                          'recovers what it holds)', file=sys.stderr, flush=True)
                    self._check_recorder()
                    continue
                raise RuntimeError(f'node process {p.hvts_ns or p.hvts_exe} exited with '
                                   f'{p.returncode}: {self.log_tail(p)}')

    def _wait_all(self, missing, what: str, timeout: float = STARTUP_TIMEOUT):
        """wait_for until missing() (the names still missing) is empty; the TimeoutError names them."""
        self.wait_for(lambda: not missing(), timeout, what=lambda: f'{what} {", ".join(missing())}')

    def wait_for(self, pred, timeout=60.0, progress=None, what=None):
        """Spin until pred() holds; TimeoutError after timeout [s] of wall time, naming what
        (a str, or a callable giving one: what is still missing) if given."""
        end = time.monotonic() + timeout
        last = 0.0
        while not pred():
            if time.monotonic() > end:
                missing = (what() if callable(what) else what) or 'condition not met'
                raise TimeoutError(f'harness: {missing} within {timeout} s')
            if time.monotonic() - self._last_process_check > PROCESS_CHECK_PERIOD:
                self._last_process_check = time.monotonic()
                self._check_processes()
            self.check_interrupt()
            if self.exclusive_domain and time.monotonic() - self._last_domain_check > 1.0:
                self._last_domain_check = time.monotonic()
                self._check_domain_free()
            self.executor.spin_once(timeout_sec=WAIT_SPIN_TIMEOUT)
            if progress and time.monotonic() - last > 1.0:
                last = time.monotonic()
                progress(self)

    def log_tail(self, p, n=2000):
        """The last n characters a node process wrote to stderr."""
        try:
            with open(p.hvts_log, 'rb') as f:
                return f.read().decode(errors='replace')[-n:]
        except OSError:
            return ''

    def sim_time(self):
        c = self.obs.crank
        return 0.0 if c is None else c.header.stamp.sec + c.header.stamp.nanosec * 1e-9

    def cycles(self):
        return 0 if self.obs.crank is None else self.obs.crank.cycle

    def run_cycles(self, n, timeout=600.0, progress=None):
        """Spin until n more engine cycles have begun (counted from the cycle heard now)."""
        self.run_to_cycle(self.cycles() + n, timeout, progress)

    def run_to_cycle(self, cycle, timeout=600.0, progress=None):
        """Spin until the crank states heard are of engine cycle `cycle` or later (a crank with
        stop_after_cycles = N stops on cycle N). One target, not a count from a cycle read
        earlier: reading the cycle takes in the crank states heard meanwhile (obs), so that
        `run_cycles(N - cycles())` could count from a later cycle than the one subtracted and
        wait for one past the crank's stop."""
        self.wait_for(lambda: self.cycles() >= cycle, timeout, progress)
        if self.exclusive_domain:  # once more at the end: a run shorter than discovery is checked too
            self._check_domain_free()

    def set_params(self, node, **values):
        """Set parameters of an in-process node; returns the SetParametersResult list."""
        return node.set_parameters(_params(values))

    def close(self):
        if self._closed:
            return
        self._closed = True
        try:
            self._close()
        finally:
            for sig, h in self._old_handlers.items():
                signal.signal(sig, h)
            self._old_handlers = {}

    def _stop(self, procs):
        """SIGINT procs, SIGKILL those that do not exit within 10 s (named in killed_at_stop and
        logged at ERROR: what they had not flushed is lost)."""
        for p in stop_procs(procs):
            name = p.hvts_exe + (f' {p.hvts_ns}' if getattr(p, 'hvts_ns', None) else '')
            self.killed_at_stop.append(name)
            print(f'[harness] ERROR: {name} (pid {p.pid}) did not stop within 10 s of SIGINT: killed',
                  file=sys.stderr, flush=True)

    def _close(self):
        if getattr(self, 'crank', None) is not None:
            self.crank.stop()
        # the clock and the ECU first, together: an ECU left running without the clock for
        # longer than its crank timeout reports a false crank_signal_lost and commands every
        # valve CLOSE into the bag; then the plants (each publishes its last partial batch and
        # waits up to 1 s for the recorder's and the observer's acknowledgement), then the rest
        self._stop([p for p in self.procs if p.hvts_exe in ('crank_node', 'ecu_node', 'ecu_command')])
        self._stop([p for p in self.procs if p.hvts_exe in ('plant_node', 'plant_container')])
        self._stop([p for p in self.procs if p.hvts_exe not in ('crank_node', 'recorder_node')])
        for n in getattr(self, 'plants', []):
            n.finish()  # (the executor spins below: no wait for acknowledgements)
        if getattr(self, 'rail_publisher', None) is not None:
            self.rail_publisher.publish(flush=True)
        if self.nodes:
            try:
                end = time.monotonic() + 0.3  # let the observer and the recorder drain
                while time.monotonic() < end:
                    self.executor.spin_once(timeout_sec=0.01)
            except Exception:
                pass
        if self.recorder_proc is not None:
            time.sleep(0.3)
            self._stop([self.recorder_proc])
        self._stop(self.procs)
        if self.recorder is not None:
            self.recorder.close()
        self._check_recorder()  # (a bag that failed at its last chunk or at its close)
        if getattr(self, '_taken', None) is not None:
            self._take_observed()  # the plants' last messages
            self._taken.destroy()
            self._taken = None
        for n in self.nodes:
            self.executor.remove_node(n)
            n.destroy_node()
        self.nodes = []
        self.executor.shutdown()
        self.ctx.try_shutdown()
        if self.log_dir is not None and not self.keep_log_dir and not os.environ.get('HVTS_KEEP_LOGS'):
            shutil.rmtree(self.log_dir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()



def _params(d):
    return [Parameter(k, value=v) for k, v in d.items()]
