"""A plant process's supply rail on ROS: its read-only parameters and its RailState publisher
(used by plant_container and by the harness's in-process plants)."""
from __future__ import annotations

from hvts_msgs.msg import RailState

from ..model.params import RailParams, prefixed
from ..rail import RAIL_COLUMN, RailCore
from ..schema import rail_state_topic
from ..parameters import node_spec
from .common import RELIABLE, BatchWriter, declare_model, declare_param


def declare_rail(node, sample_decimation: int) -> RailCore | None:
    """rail_id and rail.<RailParams field> on `node` (read-only: the rail is built at start);
    None when rail_id is '' (each valve fed by its own regulated supply, the paper's model)."""
    spec = node_spec('plant_container')
    rail_id = declare_param(node, spec['rail_id'])
    if not rail_id:
        return None
    values = declare_model(node, {k: p for k, p in spec.items() if k.startswith('rail.')}, 'rail')
    return RailCore(rail_id, prefixed('rail', lambda: RailParams.from_mapping(values)), sample_decimation)


class RailPublisher:
    """RailState batches of one rail on <engine>/<rail_id>/state, relative to the node: one every
    RailCore.publish_period of sim time, by default after every step of the rail (every clock
    tick). The ECU's feed-forward follows the rail pressure from them, tick by tick: 16 valves at
    7000 rpm in lockstep (`hvts bench --cycles 4 --rpm 7000`) had a worst timing error of 0.52 deg
    with a batch per tick and 1.82 deg with one every 20 ms."""

    def __init__(self, node, core: RailCore):
        self.core = core
        self.pub = node.create_publisher(RailState, rail_state_topic(core.rail_id), RELIABLE)
        self._write = BatchWriter(RailState, ('rail_id', 'valve_ids', 'first_sample', 'sample_period'), RAIL_COLUMN)

    def publish(self, flush: bool = False) -> None:
        """The rail's batch, if one is due (RailCore.take_batch); flush: what is pending (at shut-down)."""
        b = self.core.take_batch(flush)
        if b is None:
            return
        self.pub.publish(self._write(b.stamp, b.samples, b.rail_id, b.valve_ids, b.first_sample, b.sample_period))
