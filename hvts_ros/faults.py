"""The fault registry: every fault a plant can be given (its `fault` parameter, plant.FAULTS) as
one entry, saying what it does to the plant in each hosting and which ECU fault kind
(ecu.monitors.FaultKind) is expected to detect it. The plant takes its list of names from here
and the ECU's kinds are checked against it (test/test_fault_registry.py injects each fault into
the DDS-free engine in both hostings and asserts the kind is raised for that valve, or on a rail
for every valve of the rail where the entry says so).

Hostings: `own` is a valve with its own regulated supply (plant_node, a plant_container bank, the
in-process harness); `rail` is a valve fed by a shared supply rail (a rail-fed bank,
rail.RailCore). A new fault is one entry here, its effect in plant.PlantCore, and its run in the
registry's test.
"""
from __future__ import annotations

from dataclasses import dataclass

from .ecu.monitors import FaultKind


@dataclass(frozen=True)
class InjectedFault:
    name: str                      # the plant's `fault` value
    own: str                       # what it does to a valve with its own regulated supply
    rail: str                      # what it does to a rail-fed valve
    detected_by: FaultKind | None  # the ECU fault kind raised for the valve (None: no fault)
    rail_wide: bool = False        # on a rail, detected_by is raised for every valve of the rail


REGISTRY = (
    InjectedFault('none', 'a normal valve', 'a normal valve', None),
    InjectedFault('supply_loss',
                  "the pump's pressure set point falls to 40 % (at least 1 MPa): a failing regulator",
                  "the valve's supply line is cut off from the rail (RailValve.set_supply_line: a blocked "
                  'or broken line): its distributor drains the oil left in the line; the rail runs on',
                  FaultKind.SUPPLY_PRESSURE_LOW),
    InjectedFault('slow_spool', 'the solenoid force falls to 30 % (a weak coil): the spool moves late',
                  'the same', FaultKind.SLOW_SPOOL),
    InjectedFault('stuck_spool', 'the spool seizes at its last commanded stop: commands are received '
                  '(counted as ignored_stuck) but have no effect', 'the same', FaultKind.NO_VALVE_EVENTS),
    InjectedFault('nonfinite_state', 'a NaN is written into chamber pressure p_A: the numerical guard '
                  'trips and the valve goes to its safe state (seated, CLOSE held), sending no events',
                  "the NaN reaches the shared rail's pressure: the rail's guard trips and every valve on "
                  'the rail goes to its safe state', FaultKind.NO_VALVE_EVENTS, rail_wide=True),
)
INJECTED = {f.name: f for f in REGISTRY}
FAULT_NAMES = tuple(INJECTED)  # plant.FAULTS
