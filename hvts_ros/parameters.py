"""Every node's parameters in one spec (no ROS): name, type, default, range or choices, unit,
description, read-only, and the nodes that declare it.

    from hvts_ros.parameters import node_spec
    p = node_spec('crank_node')['engine_speed_rpm']
    p.check(5000.0)          # the value, or ParameterError naming the parameter, value and range

A `Param` is one entry; the groups below are the tables of the cores that use them (CRANK for
crank.CrankCore, PLANT_SETTINGS for plant.PlantCore, LOOP and MONITOR for ecu.EcuCore) and of
the nodes (CYLINDERS, VALVES_PER_CYLINDER, PLANT, ECU, JOINT_STATES, CONTAINER,
recorder_params). `node_spec(node)` is the whole list of one node, the model's parameter sets
included (ValveParams for a plant by field name, `cylinder.<name>` and `rail.<name>`
read-only). From it come: nodes/common.declare_param
(the descriptor: description with unit, range, read-only), the on-set checks (Param.check),
the `hvts` flags' bounds and choices (cli.BENCH_FLAGS), the comments of config/engine.yaml
(yaml_comment) and docs/parameters.md (render_docs); test/test_parameter_spec.py fails where
one of them disagrees with the spec (`python -m hvts_ros.parameters` rewrites both files).

A parameter that is not read-only takes effect when set at run time (test/test_parameter_effect.py
sets each one on its node), or is refused with the reason.
"""
from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, replace
from typing import Any

from .engine import MAX_CYLINDERS, MAX_RPM
from .model.params import ParameterError


def check_number(name: str, value, lo, hi, unit: str = '', integer: bool = False):
    """value if it is a finite number (an integer if `integer`) in [lo, hi], else
    ParameterError naming the parameter, the value and the range."""
    kind = 'an integer' if integer else 'a number'
    allowed = f'{kind} in [{lo}, {hi}]' + (f' {unit}' if unit else '')
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or (integer and not float(value).is_integer())):
        raise ParameterError(name, value, allowed)
    if not math.isfinite(value) or not lo <= value <= hi:
        raise ParameterError(name, value, allowed)
    return value


@dataclass(frozen=True)
class Param:
    """One parameter. Its type is its default's (bool, int, float, str, or a list of float or
    str: `kind` names it for an empty default); lo and hi bound a number (both or neither),
    choices list the values allowed (a string or an integer)."""
    name: str
    default: Any
    description: str
    unit: str = ''
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    read_only: bool = False
    nodes: tuple = ()
    kind: str = ''
    lo_open: bool = False  # lo itself not allowed

    @property
    def type(self) -> str:
        """'bool', 'int', 'float', 'str', 'float[]', 'int[]' or 'str[]'."""
        if self.kind:
            return self.kind
        d = self.default
        if isinstance(d, bool):
            return 'bool'
        if isinstance(d, int):
            return 'int'
        if isinstance(d, float):
            return 'float'
        if isinstance(d, str):
            return 'str'
        return 'str[]' if d and isinstance(d[0], str) else 'float[]'

    def allowed(self) -> str:
        """The allowed values, as a ParameterError states them."""
        t = self.type
        if self.choices:
            return ' or '.join(repr(c) for c in self.choices)
        if t == 'bool':
            return 'true or false'
        if t == 'int[]':  # (each entry in [lo, hi])
            return f'a list of integers in [{self.lo}, {self.hi}]' if self.lo is not None else 'a list of integers'
        if self.lo is not None:
            return (f"{'an integer' if t == 'int' else 'a number'} in {'(' if self.lo_open else '['}{self.lo}, "
                    f"{self.hi}]" + (f' {self.unit}' if self.unit else ''))
        return {'int': 'an integer', 'float': 'a number', 'str': 'a string', 'float[]': 'a list of numbers',
                'str[]': 'a list of strings'}[t] + (f' [{self.unit}]' if self.unit and t.endswith('[]') else '')

    def check(self, value, name: str | None = None):
        """value if allowed, else ParameterError naming the parameter (`name`, default its
        own), the value and what is allowed. Numbers: finite and within [lo, hi]."""
        name = name or self.name
        t = self.type
        if self.choices:
            if isinstance(value, bool) or value not in self.choices:
                raise ParameterError(name, value, self.allowed())
            return value
        if t == 'bool':
            if not isinstance(value, bool):
                raise ParameterError(name, value, self.allowed())
            return value
        if t in ('int', 'float'):
            if self.lo is not None:
                try:
                    check_number(name, value, self.lo, self.hi, self.unit, integer=t == 'int')
                except ParameterError:
                    raise ParameterError(name, value, self.allowed()) from None
                if self.lo_open and value == self.lo:
                    raise ParameterError(name, value, self.allowed())
                return value
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(name, value, self.allowed())
            return value
        if t == 'str':
            if not isinstance(value, str):
                raise ParameterError(name, value, self.allowed())
            return value
        elem = str if t == 'str[]' else int if t == 'int[]' else (int, float)
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__') or \
                not all(isinstance(v, elem) and not isinstance(v, bool) for v in value):
            raise ParameterError(name, value, self.allowed())
        if t == 'int[]' and self.lo is not None and not all(self.lo <= v <= self.hi for v in value):
            raise ParameterError(name, value, self.allowed())
        return value

    def described(self) -> str:
        """The descriptor's description: description [unit], (read-only: set at start)."""
        return (self.description + (f' [{self.unit}]' if self.unit else '')
                + (' (read-only: set at start)' if self.read_only else ''))


def table(*params: Param, nodes: tuple = ()) -> dict[str, Param]:
    """name -> Param, each given the nodes (unless it names its own)."""
    return {p.name: (p if p.nodes or not nodes else replace(p, nodes=nodes)) for p in params}


def from_model(name: str, m: dict, read_only: bool, nodes: tuple) -> Param:
    """The Param of one field of a model parameter set (model.params.ParamSet.spec() entry)."""
    d = m['default']
    if isinstance(d, tuple):  # a measured trace: a double array, empty by default
        return Param(name, list(d), m['description'], m['unit'], read_only=read_only, nodes=nodes, kind='float[]')
    if 'choices' in m:
        return Param(name, d, m['description'], m['unit'], choices=tuple(m['choices']), read_only=read_only,
                     nodes=nodes)
    return Param(name, float(d), m['description'], m['unit'], m['lo'], m['hi'], read_only=read_only, nodes=nodes,
                 lo_open=bool(m.get('lo_open')))


# --- the engine, as every node that needs it declares it ------------------------------------
CYLINDERS = Param('cylinders', 4, "the engine's cylinders (their firing order places each valve's cylinder in "
                  'the cycle)', '', 1, MAX_CYLINDERS, read_only=True,
                  nodes=('ecu_node', 'plant_node', 'joint_state_node'))
VALVES_PER_CYLINDER = Param('valves_per_cylinder', 4, 'valves per cylinder: 2 (1 intake + 1 exhaust) or 4 '
                            '(2 + 2)', choices=(2, 4), read_only=True, nodes=('ecu_node', 'joint_state_node'))

# --- crank_node (crank.CrankCore) ------------------------------------------------------------
MODES = ('lockstep', 'realtime')
CRANK = table(
    Param('engine_speed_rpm', 3000.0, 'engine speed set point', 'rpm', 0.0, MAX_RPM),
    Param('speed_ramp_rpm_per_s', 2000.0, 'speed ramp rate toward a new set point', 'rpm/s', 1.0, 1e6),
    Param('mode', 'lockstep', 'how the clock is paced: lockstep waits for every plant and the ECU, realtime '
          'follows the wall clock', choices=MODES, read_only=True),
    Param('real_time_factor', 1.0, 'sim seconds per wall second (realtime)', '1', 1e-3, 100.0),
    Param('tick_period', 0.005, 'sim time between clock ticks (every node keeps time in whole ticks)', 's',
          1e-5, 0.01, read_only=True),
    Param('lockstep_plants', 0, 'number of plants to wait for', '', 0, 10000),
    Param('lockstep_ecu', True, 'lockstep also waits for the ECU (ecu_progress or ecu_reached)'),
    Param('lockstep_timeout', 3.0, 'wall time after which a silent plant is left out of the lockstep', 's',
          0.01, 3600.0),
    Param('start_gate_subscribers', 0, 'also hold t = 0 until crank_state has this many subscriptions '
          '(a harness counts its plants, ECU, observer and recorder)', '', 0, 10000),
    Param('stop_after_cycles', 0, 'stop advancing after this many cycles (0: never)', '', 0, 10**9),
    Param('crank_signal', True, 'crank sensor signal present (false: injected crank sensor loss; the crank '
          'states go on, flagged crank_signal false)'),
    nodes=('crank_node',))

# --- plant_node (plant.PlantCore) ------------------------------------------------------------
PLANT_SETTINGS = table(
    Param('max_command_horizon', 1.0, 'commands further ahead of the plant time are rejected', 's', 1e-3, 100.0),
    Param('status_period', 0.0, 'sim time between PlantStatus messages; 0: after every clock tick (what the '
          'lockstep needs)', 's', 0.0, 10.0),
    Param('publish_period', 0.05, 'sim time between state batches (20 Hz: each message costs the plant and '
          'every subscriber some 20-50 us of CPU, whatever its size)', 's', 1e-4, 1.0),
    Param('driver_watchdog', 0.5, 'sim time without a command after an OPEN or HOLD after which the solenoid '
          'driver falls back to CLOSE', 's', 1e-3, 100.0),
    Param('max_crank_step', 0.5, 'crank states further ahead of the plant time are refused', 's', 1e-4, 100.0),
    Param('max_command_rate', 1000.0, 'commands per second of sim time a valve accepts beyond a burst of 32 '
          '(an ECU sends about 3 per engine cycle: 230 at 9000 rpm); the excess is refused as rate_limited',
          '1/s', 1.0, 1e6),
    nodes=('plant_node',))
PLANT = table(
    Param('valve_id', 'cyl1_intake1', 'valve simulated by this plant', read_only=True),
    Param('start_gate_subscribers', 0, 'wait, before joining the clock, until the state topic has this many '
          'subscriptions (observer, recorder) and the event topic one more (the ECU); 0: do not wait', '',
          0, 1000, read_only=True),
    Param('start_gate_event_subscribers', 0, 'wait, before joining the clock, until the event topic has at '
          'least this many subscriptions (an observer that takes the events and not the states, the ECU, the '
          'recorder); 0: as start_gate_subscribers says', '', 0, 1000, read_only=True),
    Param('sample_decimation', 10, 'publish every n-th RK4 step', '', 1, 100000, read_only=True),
    nodes=('plant_node',))

# --- ecu_node (ecu.EcuCore) --------------------------------------------------------------------
LOOP = table(
    Param('loop_gain', 0.8, 'closed-loop gain on the delay error', '1', 0.0, 1.0),
    Param('lead_time', 0.025, 'commands are sent this far ahead (more than the crank tick_period plus the '
          'latency)', 's', 1e-4, 0.1),
    Param('revise_threshold_deg', 0.05, 'a command sent and not yet due is sent again (SolenoidCommand '
          'supersedes) when the time predicted for its target moves by more than this crank angle at the current '
          'speed (0.05 deg: 2.8 us at 3000 rpm, 1.2 us at 7000 rpm); 360: never', 'deg', 1e-3, 360.0),
    nodes=('ecu_node',))
MONITOR = table(
    Param('supply_pressure_min', 12e6, 'supply pressure below which supply_pressure_low is raised', 'Pa',
          1e5, 1e8),
    Param('slow_spool_factor', 1.25, 'measured / nominal opening delay that raises slow_spool', '1', 1.0, 100.0),
    Param('event_timeout_cycles', 2.0, 'engine cycles without an event after an OPEN that raise no_valve_events',
          'cycles', 0.5, 1000.0),
    Param('crank_timeout_ticks', 10.0, 'crank states in a row without the crank signal that raise '
          'crank_signal_lost', 'ticks', 2.0, 1e6),
    Param('crank_timeout_wall', 5.0, "wall time without a crank state that raises crank_signal_lost (longer "
          "than the crank's lockstep_timeout)", 's', 0.05, 600.0),
    Param('clash_margin_deg', 5.0, 'a valve must be below the timing threshold within this many degrees of '
          'the gas-exchange TDC', 'deg', 0.0, 90.0),
    Param('max_crank_step', 0.5, 'crank states further ahead of the last one are refused', 's', 1e-4, 100.0),
    Param('lift_tolerance', 0.1e-3, 'a partial lift further than this from its target, with its HOLD delay '
          'held at the end of its branch, raises lift_off_target', 'm', 1e-6, 0.01),
    nodes=('ecu_node',))
DEFAULT_RAIL_ID = 'rail'  # the rail of hvts bench's engine (rail.RailCore), which the ECU follows by default
ECU = table(
    Param('closed_loop', True, 'correct the delays from the valve events'),
    Param('rail_ids', [DEFAULT_RAIL_ID], 'supply rails whose RailState on <rail_id>/state gives the feed-forward '
          'the rail pressure; [] none', read_only=True, kind='str[]'),
    Param('start_gate_subscribers', [], 'per cylinder (cyl1, cyl2, ...): act on no crank state until its '
          'command topic has this many subscriptions (a harness counts the cylinder\'s plant processes and the '
          'recorder), so that no command goes out before its plants listen; [] do not wait', '', 0, 1000,
          read_only=True, kind='int[]'),
    nodes=('ecu_node',))

# --- the other nodes ---------------------------------------------------------------------------
JOINT_STATES = table(
    Param('max_lag', 0.5, 'sim time a tick waits for a silent valve before it is published with NaN for that '
          'valve', 's', 0.0, 10.0, read_only=True),
    Param('valve_ids', [], 'the valves, in this order; unset: those of cylinders and valves_per_cylinder',
          read_only=True, kind='str[]'),
    nodes=('joint_state_node',))
def recorder_params() -> dict[str, Param]:
    """recorder_node's parameters (its default exclusions named by schema)."""
    from .schema import CLOCK_TOPIC, PLANT_STATUS_TOPIC
    exclude = [CLOCK_TOPIC, PLANT_STATUS_TOPIC, '/rosout', '/parameter_events']
    return table(
        Param('bag_path', '', 'output bag folder; empty: hvts_bag_<date>_<time> in the working directory; must '
              'not exist yet', read_only=True),
        Param('topics', [], 'topics to record (relative names in the engine namespace, or absolute); empty: every '
              "topic of the engine and /diagnostics", kind='str[]'),
        Param('exclude_topics', exclude, 'topics not recorded when topics is empty', kind='str[]'),
        Param('discovery_period', 0.2, 'wall time between graph polls for new topics', 's', 0.01, 10.0),
        Param('chunk_period', 1.0, 'wall time after which an MCAP chunk is closed and flushed (what a SIGKILL '
              'can lose at most)', 's', 0.001, 60.0),
        Param('log_time', 'sim', "clock of the bag's log times: sim (the newest crank state stamp of the engine) "
              'or system', choices=('sim', 'system'), read_only=True),
        Param('compression', 'zstd_fast', 'MCAP chunk compression: zstd_fast (zstd at level -5, as rosbag2\'s MCAP '
              'preset zstd_fast), zstd (level 3, the MCAP writers\' default: a third smaller, six times the CPU), none',
              choices=('zstd_fast', 'zstd', 'none'), read_only=True),
        nodes=('recorder_node',))


CONTAINER = table(
    Param('valve_ids', ['cyl1_intake1'], 'valves hosted in this process, one plant node each', read_only=True),
    Param('rail_id', '', "supply rail of this process's valves: '' each valve its own regulated supply (the "
          "paper's model); a name: one rail, integrated with the valves, feeds them all", read_only=True),
    nodes=('plant_container',))

NODES = ('crank_node', 'ecu_node', 'plant_node', 'plant_container', 'joint_state_node', 'recorder_node')
# declared by rclpy itself on every node (not in node_spec)
ROS_BUILTIN = table(
    Param('use_sim_time', False, 'every node on engine time: crank_node, the time source, forces it off'),
    Param('start_type_description_service', True, "rclpy's type description service", read_only=True))


def gas_load_params(nodes: tuple = ('ecu_node', 'plant_node')) -> dict[str, Param]:
    """gas_load, cylinders and cylinder.<name> (model.cylinder.CylinderParams), read-only: the
    cylinder pressure on the valve heads, for the plants and the ECU's feed-forward alike."""
    from .model.cylinder import CylinderParams
    spec = CylinderParams.spec()
    choices = ('none',) + tuple(spec['combustion']['choices'])
    out = table(Param('gas_load', 'none', "cylinder pressure on the valve head: 'none', or the trace of its "
                      'cylinder: ' + ', '.join(choices[1:]) + ' (model/cylinder.py)', choices=choices,
                      read_only=True, nodes=nodes),
                CYLINDERS)
    out.update({f'cylinder.{n}': from_model(f'cylinder.{n}', m, True, nodes)
                for n, m in spec.items() if n != 'combustion'})
    return out


def timing_map_params() -> dict[str, Param]:
    """The ECU's timing map (ecu.timing_map.DEFAULT_MAP; validate_timing_map checks it whole)."""
    from .ecu.timing_map import DEFAULT_MAP
    def unit(k):
        return 'rpm' if k == 'timing_map_rpm' else 'm' if 'lift' in k else 'deg'
    def desc(k):
        if k == 'timing_map_rpm':
            return 'engine speeds of the timing map'
        if 'lift' in k:
            return f'peak {k.split("_")[0]} lift aimed at, at each timing_map_rpm; 0: full lift (no HOLD)'
        kind, event = k.split('_')[:2]
        return (f'crank angle of the {kind} {"opening" if event == "open" else "closing"} at each timing_map_rpm '
                "(in the cylinder's own cycle, 0 = its intake TDC, at the timing lift threshold)")
    return table(*(Param(k, list(v), desc(k), unit(k), kind='float[]') for k, v in DEFAULT_MAP.items()),
                 nodes=('ecu_node',))


@functools.lru_cache(maxsize=None)
def node_spec(node: str) -> dict[str, Param]:
    """Every parameter `node` declares (the rclpy built-ins apart), name -> Param, in its order."""
    from .faults import FAULT_NAMES
    from .model.params import RailParams, ValveParams
    n = (node,)
    if node == 'crank_node':
        return dict(CRANK)
    if node == 'ecu_node':
        return {**gas_load_params(), 'valves_per_cylinder': VALVES_PER_CYLINDER, **timing_map_params(),
                **LOOP, **MONITOR, **ECU}
    if node == 'plant_node':
        return {**PLANT, **PLANT_SETTINGS,
                'fault': Param('fault', 'none', 'fault injection: ' + ', '.join(FAULT_NAMES), choices=FAULT_NAMES,
                               nodes=n),
                # dt read-only: the sample grid is fixed at start (PlantCore.configure refuses another)
                **{k: from_model(k, m, k == 'dt', n) for k, m in ValveParams.spec().items()},
                **gas_load_params()}
    if node == 'plant_container':
        return {**CONTAINER,
                **{f'rail.{k}': from_model(f'rail.{k}', m, True, n) for k, m in RailParams.spec().items()}}
    if node == 'joint_state_node':
        return {'cylinders': CYLINDERS,
                'valves_per_cylinder': VALVES_PER_CYLINDER, **JOINT_STATES}
    if node == 'recorder_node':
        return recorder_params()
    raise ParameterError('node', node, ', '.join(NODES))


# --- generated text: config/engine.yaml's comments, docs/parameters.md ------------------------
def _summary(text: str, cut: str = r';| \(') -> str:
    """text up to its first ';' or ' (' (a YAML comment's length)."""
    return re.split(cut, text, maxsplit=1)[0]


def yaml_comment(p: Param) -> str:
    """The comment of p's line in a params file: [unit] and the description's first clause;
    for a string of choices, the choices and the description up to its first ':'."""
    if p.choices and p.type == 'str':
        return ' | '.join(p.choices) + ': ' + _summary(p.description, r';| \(|: ')
    return (f'[{p.unit}] ' if p.unit else '') + _summary(p.description)


YAML_COMMENT_COLUMN = 35  # where a new comment starts (unless its line is longer)
_YAML_LINE = re.compile(r'^(?P<indent> *)(?P<key>[A-Za-z_][A-Za-z0-9_]*):(?P<value>[^#]*?)(?P<pad> *)(?:#.*)?$')


def yaml_params(text: str):
    """(line number, section, parameter name, value text) of every parameter line of a params
    file (the keys under ros__parameters, nested keys joined by '.')."""
    section, path = None, []
    for i, line in enumerate(text.splitlines()):
        m = _YAML_LINE.match(line)
        if not m or line.lstrip().startswith('#'):
            if line and not line.startswith((' ', '#')) and line.rstrip().endswith(':'):
                section = line.rstrip()[:-1]
            continue
        depth = len(m['indent']) // 2
        if depth == 0:
            section, path = m['key'], []
            continue
        if depth == 1:  # ros__parameters
            path = []
            continue
        path = path[:depth - 2] + [m['key']]
        if m['value'].strip():
            yield i, section, '.'.join(path), m['value'].strip()


def section_params(section: str) -> dict[str, Param]:
    """The parameters a params-file section reaches: /** every node's, /**/<node> that node's."""
    node = section.rsplit('/', 1)[-1]
    if node == '**':
        out = dict(ROS_BUILTIN)
        for n in NODES:
            for k, p in node_spec(n).items():
                out.setdefault(k, p)
        return out
    return {**ROS_BUILTIN, **node_spec(node)}


def render_yaml(text: str) -> str:
    """text (a params file) with the comment of every parameter line from the spec, aligned as
    it was; a line whose name is not a parameter of its section raises ParameterError."""
    lines = text.splitlines()
    for i, section, name, _value in yaml_params(text):
        spec = section_params(section)
        if name not in spec:
            raise ParameterError(name, _value, f'a parameter of {section}')
        line = lines[i]
        head = line.split('#', 1)[0].rstrip()
        col = max(len(head) + 1, line.find('#') if '#' in line else YAML_COMMENT_COLUMN)
        lines[i] = head.ljust(col) + '# ' + yaml_comment(spec[name])
    return '\n'.join(lines) + '\n'


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f'{v:g}'
    if isinstance(v, list):
        return '[' + ', '.join(_fmt(x) for x in v) + ']'
    return repr(v) if isinstance(v, str) else str(v)


def _range(p: Param) -> str:
    if p.choices:
        return ', '.join(_fmt(c) for c in p.choices)
    if p.lo is not None:
        return f"{'(' if p.lo_open else '['}{_fmt(p.lo)}, {_fmt(p.hi)}]"
    return ''


DOCS_HEAD = """# Parameters of each node

Generated from `hvts_ros/parameters.py` (`python -m hvts_ros.parameters`; a unit test fails when
this file disagrees with it). Every parameter is declared with its description, unit and range
(`scripts/ros2_param.py describe NODE NAME` in the virtualenv, `ros2 param describe` with a ROS 2
install: [ros2.md](ros2.md)); `config/engine.yaml` holds the defaults in ROS parameter form. Values
are SI, but crank angles in degrees (`_deg`) and engine speeds in rpm (`_rpm`). A parameter marked
*start* is read-only (set at start: `-p`, a params file, the harness's arguments); every other one
takes effect when set at run time, or the set is refused with the parameter, the value and the
allowed range. Every node also has rclpy's `use_sim_time` (crank_node, the time source, refuses
true).
"""


def render_docs() -> str:
    """docs/parameters.md: one table per node."""
    out = [DOCS_HEAD]
    for node in NODES:
        out.append(f'\n## {node}\n\n| name | type | default | range | unit | set | description |\n'
                   '|---|---|---|---|---|---|---|')
        for name, p in node_spec(node).items():
            desc = p.description.replace('|', '\\|')
            out.append(f'| `{name}` | {p.type} | {_fmt(p.default)} | {_range(p)} | {p.unit} | '
                       f'{"start" if p.read_only else "run time"} | {desc} |')
    return '\n'.join(out) + '\n'


def main(argv=None) -> int:
    """Rewrite config/engine.yaml's comments and docs/parameters.md from the spec."""
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    yaml_path, docs_path = root / 'config' / 'engine.yaml', root / 'docs' / 'parameters.md'
    yaml_path.write_text(render_yaml(yaml_path.read_text()))
    docs_path.write_text(render_docs())
    print(f'{yaml_path}\n{docs_path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
