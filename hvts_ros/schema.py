"""The graph's vocabulary in one place (no rclpy): topic names and namespaces, the solenoid
command enum, the fields of samples and events and the plain data classes of events and plant
statuses. Names, enums and data classes only: the conversions between messages and the cores'
values are in wire.py (stamps, PlantStatus), the reading of raw CDR in cdr.py, the checks of
parameter values in parameters.py.

Everything a message definition states (the command constants, the field names of
ValveEvent, ValveState and PlantStatus) is read from the generated hvts_msgs classes,
so a field added to a .msg file reaches the nodes, the recorder tables and the analysis
without a second list to keep in step.
"""
from __future__ import annotations

import math
import re
from dataclasses import field, make_dataclass
from enum import IntEnum

from hvts_msgs.msg import PlantStatus, SolenoidCommand, ValveEvent, ValveState

from .model.equations import U_CLOSE, U_HOLD, U_OPEN
from .model.integrator import C_ENERGY, C_LIFT, C_PA, C_PB, C_PS, C_SPOOL, C_T, C_VEL
from .model.params import ParameterError

# topics -------------------------------------------------------------------------------
# One engine lives under one ROS namespace, the engine namespace (default '/'), moved as
# any ROS graph is (`-r __ns:=/engine_a`, Node(namespace=...)); two engines in two
# namespaces share a domain without hearing each other. crank, ECU, recorder and a
# harness's observer live in the engine namespace and use these RELATIVE names, which rcl
# resolves against it: crank_state -> /engine_a/crank_state.
CLOCK_TOPIC = 'clock'                # rosgraph_msgs/Clock of the engine (/clock in the root)
CRANK_STATE_TOPIC = 'crank_state'
ECU_REACHED_TOPIC = 'ecu_reached'
VALVE_EVENTS_TOPIC = 'valve_events'  # ValveEventArray, one per plant process and crank state with events
PLANT_STATUS_TOPIC = 'plant_status'
VALVE_STATE_TOPIC = 'state'          # relative to a plant's own namespace <engine>/<valve_id>
# absolute: the diagnostic aggregators' convention; each status names its engine (diagnostic_name)
DIAGNOSTICS_TOPIC = '/diagnostics'
# sensor_msgs/JointState of the crank and every valve (joint_state_node): the standard
# name that Foxglove, PlotJuggler and robot_state_publisher look for, relative (resolved
# in the node's namespace)
JOINT_STATES_TOPIC = 'joint_states'
# hvts_msgs/EcuProgress of the project's ECU (commands sent, events taken in): the lockstep
# crank's delivery handshake; an ECU of your own may report on ECU_REACHED_TOPIC instead
ECU_PROGRESS_TOPIC = 'ecu_progress'
COMMANDS_TOPIC = 'solenoid_commands'  # SolenoidCommandArray, per cylinder (command_topic)
# commands at most in one SolenoidCommandArray that a plant reads (a larger one is refused whole:
# it would hold the plants of its process for as long as it takes to read; the ECU sends a few)
MAX_COMMANDS_PER_ARRAY = 64
# events at most in one ValveEventArray: a writer sends more in several, a reader refuses a larger
# array whole (the plants of one process seat a few valves a tick)
MAX_EVENTS_PER_ARRAY = 256
PLANT_NODE = 'plant_node'            # every plant's node name, in the namespace <engine>/<valve_id>

_NS_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*\Z')


def engine_namespace(ns) -> str:
    """A valid engine namespace, absolute and without a trailing slash ('/' for the root;
    'engine_a' -> '/engine_a'), else ParameterError."""
    text = ns if isinstance(ns, str) else None
    tokens = [] if text is None else text.strip('/').split('/') if text.strip('/') else []
    if text is None or '//' in text or not all(_NS_TOKEN.match(t) for t in tokens):
        raise ParameterError('namespace', ns, "a ROS namespace: '/' or /name[/name...], each name of "
                             'letters, digits and _, not starting with a digit')
    return '/' + '/'.join(tokens)


def engine_topic(ns: str, name: str) -> str:
    """The absolute name of `name` (relative, e.g. crank_state or cyl1/solenoid_commands) in
    engine namespace ns: '/' + name in the root. A plant needs it: its node namespace is
    <engine>/<valve_id>, one below the engine's, and rcl resolves a relative name against
    the node's own namespace only (ROS names have no `..`), so the plant names the engine's
    topics (and the ECU its plants' nodes) absolutely from the engine namespace."""
    return f'{ns.rstrip("/")}/{name}'


def parent_namespace(ns: str) -> str:
    """The namespace one above ns: /engine_a/cyl1_intake1 -> /engine_a, /cyl1_intake1 -> /."""
    return ns.rstrip('/').rpartition('/')[0] or '/'


def cylinder_name(valve_id: str) -> str:
    """The cylinder a valve belongs to, as its id names it: cyl1_intake1 -> cyl1."""
    return valve_id.partition('_')[0]


def command_topic(valve_id: str) -> str:
    """The topic of a valve's solenoid commands, relative to the engine namespace: its
    cylinder's, cyl1/solenoid_commands (SolenoidCommandArray). One message per cylinder and
    crank state carries the commands its ECU issues together for the cylinder's valves, each
    naming its valve: a cylinder's solenoid drivers share one line, a flood of one cylinder's
    commands reaches its plants (and the recorder), not the other cylinders'."""
    return f'{cylinder_name(valve_id)}/{COMMANDS_TOPIC}'


def plant_namespace(valve_id: str, ns: str = '/') -> str:
    """The node namespace of the plant of one valve: <engine namespace>/<valve_id> (in every
    hosting: harness, one process per plant, plant_container)."""
    return engine_topic(ns, valve_id)


def state_topic(valve_id: str, ns: str = '/') -> str:
    """ValveState batches of one valve, absolute: <engine>/<valve_id>/state (the plant's own
    relative `state`, under its node namespace)."""
    return engine_topic(plant_namespace(valve_id, ns), VALVE_STATE_TOPIC)


def rail_state_topic(rail_id: str, ns: str | None = None) -> str:
    """RailState batches of one supply rail: <rail_id>/state, relative to the engine namespace
    (absolute with ns given)."""
    name = f'{rail_id}/state'
    return name if ns is None else engine_topic(ns, name)


def plant_node_name(valve_id: str, ns: str = '/') -> str:
    """Fully qualified name of the plant node of one valve: <engine>/<valve_id>/plant_node."""
    return engine_topic(plant_namespace(valve_id, ns), PLANT_NODE)


def diagnostic_name(ns: str, name: str) -> str:
    """The /diagnostics status name (and hardware_id) `name` of a node of engine ns: as it is in
    the root, prefixed with the namespace otherwise (engine_a/hvts/ecu), so that the statuses
    of engines sharing the absolute /diagnostics stay apart."""
    return name if ns in ('', '/') else f'{ns.strip("/")}/{name}'


# the solenoid command ----------------------------------------------------------------
class Command(IntEnum):
    """SolenoidCommand.command, with the message's own constants."""
    HOLD = SolenoidCommand.HOLD
    OPEN = SolenoidCommand.OPEN
    CLOSE = SolenoidCommand.CLOSE


# the model's solenoid input u for each command (equations: OPEN +1, CLOSE -1, HOLD 0)
COMMAND_U = {Command.OPEN: U_OPEN, Command.CLOSE: U_CLOSE, Command.HOLD: U_HOLD}


def _fields(msg_type) -> tuple[str, ...]:
    return tuple(k for k in msg_type.get_fields_and_field_types() if k != 'header')


COMMAND_FIELDS = _fields(SolenoidCommand)
EVENT_FIELDS = _fields(ValveEvent)      # one actuation, as published and as tabulated
STATUS_FIELDS = _fields(PlantStatus)
# the sample arrays of a ValveState batch, and the integrator's sample column of each
SAMPLE_FIELDS = tuple(k for k, v in ValveState.get_fields_and_field_types().items()
                      if v == 'sequence<double>')
SAMPLE_COLUMN = {'time': C_T, 'lift': C_LIFT, 'velocity': C_VEL, 'spool_position': C_SPOOL,
                 'p_a': C_PA, 'p_b': C_PB, 'p_supply': C_PS, 'supply_energy': C_ENERGY}
if set(SAMPLE_COLUMN) != set(SAMPLE_FIELDS):  # a field added to ValveState.msg needs its column
    raise ImportError(f'hvts_ros.schema: ValveState sample arrays {SAMPLE_FIELDS} do not match '
                      f'the integrator columns {tuple(SAMPLE_COLUMN)}')

_PY = {'string': (str, ''), 'boolean': (bool, False), 'double': (float, math.nan), 'float': (float, math.nan)}


def _data_class(msg_type, name: str, entry: bool = False):
    """A plain dataclass with the fields of a message (header left out), for the cores; entry:
    of one entry of a message whose fields are arrays, one entry per valve (PlantStatus)."""
    fields = []
    for k, v in msg_type.get_fields_and_field_types().items():
        if k == 'header':
            continue
        if entry:
            v = v.removeprefix('sequence<').removesuffix('>')
        typ, default = _PY.get(v, (int, 0))
        fields.append((k, typ, field(default=default)))
    return make_dataclass(name, fields, slots=True)


ValveEventData = _data_class(ValveEvent, 'ValveEventData')
PlantStatusData = _data_class(PlantStatus, 'PlantStatusData', entry=True)  # one valve's PlantStatus entry

# diagnostic levels (diagnostic_msgs/DiagnosticStatus and PlantStatus.level)
OK, WARN, ERROR = 0, 1, 2
