"""The graph's vocabulary in one place (no rclpy): topic names, the solenoid command enum,
the fields of samples and events, and sim-time stamps.

Everything a message definition states (the command constants, the field names of
ValveEvent, ValveState and PlantStatus) is read from the generated hvts_msgs classes,
so a field added to a .msg file reaches the nodes, the recorder tables and the analysis
without a second list to keep in step.
"""
from __future__ import annotations

import math
from dataclasses import field, make_dataclass
from enum import IntEnum

from hvts_msgs.msg import PlantStatus, SolenoidCommand, ValveEvent, ValveState

from .model.equations import U_CLOSE, U_HOLD, U_OPEN
from .model.integrator import C_ENERGY, C_LIFT, C_PA, C_PB, C_PS, C_SPOOL, C_T, C_VEL
from .model.params import ParameterError

# topics (absolute names) -------------------------------------------------------------
CLOCK_TOPIC = '/clock'
CRANK_STATE_TOPIC = '/crank_state'
ECU_REACHED_TOPIC = '/hvts/ecu_reached'
VALVE_EVENTS_TOPIC = '/hvts/valve_events'
PLANT_STATUS_TOPIC = '/hvts/plant_status'
DIAGNOSTICS_TOPIC = '/diagnostics'
# sensor_msgs/JointState of the crank and every valve (joint_state_node): the standard
# name that Foxglove, PlotJuggler and robot_state_publisher look for, relative (resolved
# in the node's namespace)
JOINT_STATES_TOPIC = 'joint_states'


def command_topic(cylinder: int) -> str:
    """Solenoid commands of one cylinder's valves, e.g. /cyl1/solenoid_command."""
    return f'/cyl{int(cylinder)}/solenoid_command'


def state_topic(valve_id: str) -> str:
    """ValveState batches of one valve, e.g. /hvts/cyl1_intake1/state."""
    return f'/hvts/{valve_id}/state'


def plant_node_name(valve_id: str) -> str:
    """Fully qualified name of the plant node of one valve (it runs in the namespace
    /<valve_id> in every hosting: harness, one process per plant, plant_container)."""
    return f'/{valve_id}/plant_node'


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


def _data_class(msg_type, name: str):
    """A plain dataclass with the fields of a message (header left out), for the cores."""
    fields = []
    for k, v in msg_type.get_fields_and_field_types().items():
        if k == 'header':
            continue
        typ, default = _PY.get(v, (int, 0))
        fields.append((k, typ, field(default=default)))
    return make_dataclass(name, fields, slots=True)


ValveEventData = _data_class(ValveEvent, 'ValveEventData')
PlantStatusData = _data_class(PlantStatus, 'PlantStatusData')

# diagnostic levels (diagnostic_msgs/DiagnosticStatus and PlantStatus.level)
OK, WARN, ERROR = 0, 1, 2


# sim-time stamps ---------------------------------------------------------------------
def stamp_to_s(stamp) -> float:
    """builtin_interfaces/Time (or anything with sec and nanosec) -> seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def s_to_sec_nanosec(t: float) -> tuple[int, int]:
    """Seconds -> (sec, nanosec) of a builtin_interfaces/Time, rounded to the nanosecond."""
    ns = int(round(t * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


# parameter checks ----------------------------------------------------------------------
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
