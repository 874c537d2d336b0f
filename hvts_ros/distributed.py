"""One engine over several hosts: node processes placed on hosts of one ROS domain.

DDS is the distributed engine: the nodes find each other by discovery and exchange the same
topics whatever host they run on, so spreading an engine is a matter of where each process
starts (docs/distributed.md). This module starts the node executables
(`python -m hvts_ros.nodes.<name> --ros-args ...`, what `ros2 run` would start) on a chosen
host, and makes hosts for a test on one machine: two Linux network namespaces joined by a
veth pair (root only), each with its own network stack, so that DDS traffic between them
crosses the pair as it would cross a wire.

    with NetnsPair(f'hvtsA{os.getpid()}', f'hvtsB{os.getpid()}', '10.77.5') as net:
        nodes = NodeSet(domain_id=95, log_dir=tmp)
        nodes.start('recorder_node', {'bag_path': bag}, netns=net.a)
        nodes.start('plant_container', {'valve_ids': ['cyl1_intake1']}, netns=net.b)
        ...
        nodes.stop()

Start the crank last, once every other node is heard: the ECU acts on the crank states that the
start gate repeats at t = 0, and a command it sends before a plant's subscription is matched is
lost (volatile). `python -m hvts_ros.distributed ready VALVE_ID...` waits for that on a host.

Processes get ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE (SUBNET by default: discovery
beyond localhost, by multicast on the attached subnets) and FASTDDS_BUILTIN_TRANSPORTS=UDPv4
(Fast DDS's shared-memory transport would join two processes of one machine past the network
namespaces, so the traffic would not cross the pair). The variable holds with SUBNET only: with
LOCALHOST, rmw_fastrtps maps its shared-memory ports whatever the variable says.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import yaml

from .dds import DOMAIN_IDS
from .procs import die_with_parent
from .procs import stop as stop_procs

# the order in which a graph is stopped: clock and ECU together (an ECU without its clock
# reports a crank loss), then the plants (each flushes its last batch), then the recorder
STOP_ORDER = (('crank_node', 'ecu_node'), ('plant_node', 'plant_container'), ('recorder_node',))


def _ip(*args):
    r = subprocess.run(['ip', *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"'ip {' '.join(args)}' failed ({r.returncode}): {r.stderr.strip()}")
    return r.stdout


class NetnsPair:
    """Two network namespaces a and b joined by a veth pair: <subnet>.1/24 in a, <subnet>.2/24
    in b, the links and lo up in both. Removed on exit (also after a failure); deleting a
    namespace deletes its end of the pair, and with it the other end."""

    def __init__(self, a: str, b: str, subnet: str = '10.77.0'):
        if not re.fullmatch(r'(\d{1,3})\.(\d{1,3})\.(\d{1,3})', subnet) or \
                any(int(x) > 255 for x in subnet.split('.')):
            raise ValueError(f'subnet = {subnet!r} is invalid: allowed three octets, e.g. 10.77.5')
        self.a, self.b = a, b
        # interface names are at most 15 characters
        self.if_a, self.if_b = f've{a[-12:]}', f've{b[-12:]}'
        self.addr_a, self.addr_b = f'{subnet}.1', f'{subnet}.2'
        self._made = []

    def __enter__(self):
        try:
            for ns in (self.a, self.b):
                _ip('netns', 'add', ns)
                self._made.append(ns)
            _ip('link', 'add', self.if_a, 'type', 'veth', 'peer', 'name', self.if_b)
            for ns, ifname, addr in ((self.a, self.if_a, self.addr_a), (self.b, self.if_b, self.addr_b)):
                _ip('link', 'set', ifname, 'netns', ns)
                _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', ifname)
                _ip('-n', ns, 'link', 'set', ifname, 'up')
                _ip('-n', ns, 'link', 'set', 'lo', 'up')
        except BaseException:
            self.close()
            raise
        return self

    def close(self):
        # a veth end not yet moved into a namespace lives in ours: remove it too
        subprocess.run(['ip', 'link', 'del', self.if_a], capture_output=True)
        for ns in reversed(self._made):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)
        self._made = []

    def __exit__(self, *exc):
        self.close()

    def counters(self, ns: str) -> tuple[int, int]:
        """(received, sent) bytes of the veth end in namespace ns (/proc/net/dev there: IP
        packets with their IP and UDP headers, Ethernet headers included)."""
        ifname = self.if_a if ns == self.a else self.if_b
        out = subprocess.run(['ip', 'netns', 'exec', ns, 'cat', '/proc/net/dev'], capture_output=True,
                             text=True, check=True).stdout
        for line in out.splitlines():
            name, _, rest = line.partition(':')
            if name.strip() == ifname:
                f = rest.split()
                return int(f[0]), int(f[8])
        raise KeyError(f'no interface {ifname} in namespace {ns}')


def write_params(path: Path, exe: str, params: dict, ns: str | None = None) -> Path:
    """A ROS parameter YAML holding params for node exe (for plant_container: valve_ids for the
    container, the rest for each of its plant nodes), as the harness writes it."""
    node = 'plant_node' if exe == 'plant_node' else exe
    sections = {f'/{ns}/{node}' if ns else f'/**/{node}': {'ros__parameters': dict(params)}}
    if exe == 'plant_container':
        rest = {k: v for k, v in params.items() if k != 'valve_ids'}
        sections = {'/**/plant_container': {'ros__parameters': {'valve_ids': list(params['valve_ids'])}},
                    '/**/plant_node': {'ros__parameters': rest}}
    path.write_text(yaml.safe_dump(sections))
    return path


class NodeSet:
    """Node processes of one engine, each on a host (a network namespace, or None: this one).

    domain_id: ROS_DOMAIN_ID of every process; discovery_range: ROS_AUTOMATIC_DISCOVERY_RANGE
    (SUBNET reaches other hosts, LOCALHOST only this one); params_file: a parameter YAML given
    to every node before its own generated one (which wins for the same node). Each
    process's stderr (its ROS log) goes to log_dir/<name>.log."""

    def __init__(self, domain_id: int, log_dir, params_file=None, discovery_range: str = 'SUBNET'):
        lo, hi = DOMAIN_IDS
        if not (isinstance(domain_id, int) and lo <= domain_id <= hi):
            raise ValueError(f'domain_id = {domain_id!r} is invalid: allowed an integer in [{lo}, {hi}]')
        if discovery_range not in ('SUBNET', 'LOCALHOST', 'SYSTEM_DEFAULT', 'OFF'):
            raise ValueError(f'discovery_range = {discovery_range!r} is invalid: allowed SUBNET, LOCALHOST, '
                             'SYSTEM_DEFAULT or OFF')
        self.domain_id, self.params_file = domain_id, params_file
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE=discovery_range,
                        FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
        self.procs: list[subprocess.Popen] = []

    def start(self, exe: str, params: dict, netns: str | None = None, ns: str | None = None,
              name: str | None = None, env: dict | None = None) -> subprocess.Popen:
        """Start node executable exe (crank_node, ecu_node, plant_node, plant_container,
        recorder_node) with params, in network namespace netns; ns: the node's ROS namespace
        without its leading / (a lone plant_node's <engine>/<valve_id>: cyl1_intake1 in the root
        engine, engine_a/cyl1_intake1; the others' engine namespace, engine_a); env: variables for this process only (e.g.
        ROS_STATIC_PEERS, the other hosts' addresses)."""
        name = name or ns or exe
        cmd = [sys.executable, '-m', f'hvts_ros.nodes.{exe}', '--ros-args']
        if self.params_file:
            cmd += ['--params-file', str(self.params_file)]
        cmd += ['--params-file', str(write_params(self.log_dir / f'{name}.params.yaml', exe, params, ns))]
        if ns:
            cmd += ['-r', f'__ns:=/{ns}']
        if netns:
            cmd = ['ip', 'netns', 'exec', netns, *cmd]  # ip execs the node: the pid is the node's
        with open(self.log_dir / f'{name}.log', 'wb') as log:
            p = subprocess.Popen(cmd, env=dict(self.env, **(env or {})), process_group=0,
                                 stdout=subprocess.DEVNULL, stderr=log, preexec_fn=die_with_parent(os.getpid()))
        p.hvts_exe, p.hvts_name, p.hvts_log = exe, name, self.log_dir / f'{name}.log'
        self.procs.append(p)
        return p

    def wait_ready(self, valves, netns: str | None = None, recorder: bool = True, timeout: float = 60.0,
                   env: dict | None = None):
        """Run `python -m hvts_ros.distributed ready` on host netns with this set's environment:
        return once the plants, the ECU (and the recorder) are heard there; raise if not."""
        cmd = [sys.executable, '-m', 'hvts_ros.distributed', 'ready', *valves, '--timeout', str(timeout)]
        cmd += ['--no-recorder'] if not recorder else []
        if netns:
            cmd = ['ip', 'netns', 'exec', netns, *cmd]
        r = subprocess.run(cmd, env=dict(self.env, **(env or {})), capture_output=True, text=True, timeout=timeout + 60.0)
        if r.returncode != 0:
            self.check()
            raise TimeoutError(f'graph not ready on {netns or "this host"}: {r.stderr.strip()[-2000:]}')
        return r.stdout.strip()

    def log(self, p) -> str:
        return Path(p.hvts_log).read_text(errors='replace')

    def check(self):
        """Raise if a node process has exited, with the tail of its log."""
        for p in self.procs:
            if p.poll() is not None:
                raise RuntimeError(f'{p.hvts_name} exited with {p.returncode}: {self.log(p)[-2000:]}')

    def wait_log(self, p, pattern: str, timeout: float = 60.0, poll: float = 0.02) -> re.Match:
        """Wait until the log of p matches pattern (a regular expression); the match."""
        end = time.monotonic() + timeout
        rx = re.compile(pattern)
        while True:
            m = rx.search(self.log(p))
            if m:
                return m
            self.check()
            if time.monotonic() > end:
                raise TimeoutError(f'{p.hvts_name}: no {pattern!r} in its log within {timeout} s: '
                                   f'{self.log(p)[-2000:]}')
            time.sleep(poll)

    def stop(self, timeout: float = 10.0, drain: float = 0.3):
        """SIGINT the processes group by group in STOP_ORDER (the recorder after a drain of
        `drain` s), SIGKILL what is still running after timeout; returns {name: exit code}."""
        groups = [[p for p in self.procs if p.hvts_exe in g] for g in STOP_ORDER]
        groups.append([p for p in self.procs if not any(p in g for g in groups)])
        for i, group in enumerate(groups):
            if i == 2 and group:
                time.sleep(drain)
            stop_procs(group, timeout)
        return {p.hvts_name: p.returncode for p in self.procs}



def payload_by_topic(bag) -> dict[str, tuple[int, int]]:
    """{topic: (messages, bytes)} of a rosbag2 bag: the serialized (CDR) size of each message,
    what DDS carries per message before its RTPS, UDP and IP headers."""
    from rosbags.highlevel import AnyReader
    out: dict[str, list[int]] = {}
    with AnyReader([Path(bag)]) as reader:
        for conn, _t, raw in reader.messages():
            n = out.setdefault(conn.topic, [0, 0])
            n[0] += 1
            n[1] += len(raw)
    return {k: (v[0], v[1]) for k, v in out.items()}


def graph_missing(node, valves, recorder: bool = True, namespace: str = '/') -> list[str]:
    """What the graph of the engine in `namespace` still lacks, as node's participant sees it,
    before a crank may start (missing_in, on the endpoints of the engine's state and command
    topics as node sees them). Empty: nothing."""
    from .schema import command_topic, engine_topic, state_topic
    topics = {state_topic(v, namespace) for v in valves} | {engine_topic(namespace, command_topic(v)) for v in valves}
    endpoints = {t: ([(i.node_name, _participant(i)) for i in node.get_publishers_info_by_topic(t)],
                     [(i.node_name, _participant(i)) for i in node.get_subscriptions_info_by_topic(t)])
                 for t in topics}
    return missing_in(endpoints, valves, recorder, namespace)


def missing_in(endpoints: dict, valves, recorder: bool = True, namespace: str = '/') -> list[str]:
    """What an engine's graph lacks before a crank may start, from its endpoints: topic ->
    (publishers, subscriptions), each a list of (node name, participant). Each valve's state
    topic needs its plant's publisher (and a subscription: the recorder's); each cylinder's
    command topic needs the ECU's publisher, a subscription in the process of each of its
    valves' plants (the participant that publishes the valve's state: a plant_node, or the
    plant_container hosting it) and the recorder's."""
    from .nodes.common import TAKES_SUFFIX
    from .schema import command_topic, engine_topic, state_topic
    missing = []
    for v in valves:
        t = state_topic(v, namespace)
        pubs, subs = endpoints.get(t, ([], []))
        if not pubs:
            missing.append(f'{t}: no publisher (the plant of {v})')
        elif len(subs) < int(recorder):
            missing.append(f'{t}: no subscription (the recorder)')
    by_topic: dict = {}  # each cylinder's command topic -> its valves
    for v in valves:
        by_topic.setdefault(engine_topic(namespace, command_topic(v)), []).append(v)
    for t, its_valves in by_topic.items():
        pubs, subs = endpoints.get(t, ([], []))
        if not pubs:
            missing.append(f'{t}: no publisher (the ECU)')
        readers = {p for _, p in subs}
        for v in its_valves:  # the process of each valve's plant (its state's publisher) reads the topic
            hosts = {p for _, p in endpoints.get(state_topic(v, namespace), ([], []))[0]}
            if hosts and not hosts & readers:
                missing.append(f'{t}: no subscription of the plant of {v} (or its plant_container)')
        if recorder and 'recorder_node' + TAKES_SUFFIX not in {n for n, _ in subs}:  # (TakenReaders)
            missing.append(f'{t}: no subscription of the recorder')
    return missing


def _participant(info) -> tuple:
    """The DDS participant of an endpoint (rclpy's TopicEndpointInfo): its GUID prefix, the first
    12 bytes of the endpoint's gid, one per process (a plant_node, a plant_container)."""
    return tuple(info.endpoint_gid[:12])


def wait_ready(valves, recorder: bool = True, timeout: float = 60.0, domain_id: int | None = None,
               namespace: str = '/') -> list[str]:
    """Wait up to timeout [s] until graph_missing() is empty on this host's view of the domain
    (ROS_DOMAIN_ID unless domain_id) for the engine in namespace; returns what is still missing
    (empty: ready)."""
    import rclpy
    from rclpy.context import Context

    from .dds import use_profiles
    from .dds import default_domain_id
    use_profiles()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=default_domain_id() if domain_id is None else domain_id)
    try:
        node = rclpy.create_node('hvts_ready', context=ctx)
        end = time.monotonic() + timeout
        while True:  # the graph cache is updated by the middleware's own threads: no spin needed
            missing = graph_missing(node, valves, recorder, namespace)
            if not missing or time.monotonic() > end:
                return missing
            time.sleep(0.05)
    finally:
        ctx.try_shutdown()


def main(argv=None) -> int:
    """`python -m hvts_ros.distributed ready VALVE_ID... [--no-recorder] [--timeout S]`: exit 0
    once the plants of those valves, the ECU (and the recorder) are heard from this host, 1 with
    what is missing after the timeout, 2 on a bad valve id."""
    import argparse

    from .engine import parse_valve_id
    from .model.params import ParameterError
    from .schema import engine_namespace
    ap = argparse.ArgumentParser(prog='python -m hvts_ros.distributed')
    sub = ap.add_subparsers(dest='cmd', required=True)
    r = sub.add_parser('ready', help='wait until plants, ECU and recorder are heard (then start the crank)')
    r.add_argument('valves', nargs='+', help='valve ids of the engine, e.g. cyl1_intake1')
    r.add_argument('--no-recorder', action='store_true', help='no recorder in the graph')
    r.add_argument('--timeout', type=float, default=60.0, help='[s] of wall time (default 60)')
    r.add_argument('--namespace', default='/', help="the engine namespace (default '/')")
    a = ap.parse_args(argv)
    try:
        for v in a.valves:
            parse_valve_id(v)
        a.namespace = engine_namespace(a.namespace)
    except ParameterError as exc:
        print(f'hvts_ros.distributed: error: {exc}', file=sys.stderr)
        return 2
    if not 0.0 < a.timeout <= 3600.0:
        print(f'hvts_ros.distributed: error: --timeout = {a.timeout!r} is invalid: allowed (0, 3600] s',
              file=sys.stderr)
        return 2
    missing = wait_ready(a.valves, not a.no_recorder, a.timeout, namespace=a.namespace)
    if missing:
        print(f'not ready after {a.timeout:g} s: ' + '; '.join(missing), file=sys.stderr)
        return 1
    print(f'ready: {len(a.valves)} plant(s), the ECU' + ('' if a.no_recorder else ' and the recorder'))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
