"""Engine geometry and valve timing bookkeeping shared by the nodes (no ROS imports).

Crank angle runs over the 720 deg four-stroke cycle, 0 = TDC of cylinder 1 at the
start of its intake stroke. With firing order 1-3-4-2 the cylinders' cycles are
offset by 180 deg each: cylinder 1 at 0, 3 at 180, 4 at 360, 2 at 540 deg.
"""
from __future__ import annotations

import math

CYCLE = 4.0 * math.pi  # [rad] one four-stroke cycle
FIRING_ORDER_4 = (1, 3, 4, 2)


def rpm_to_rad_s(rpm: float) -> float:
    return rpm * 2.0 * math.pi / 60.0


def cylinder_offset(cylinder: int, n_cylinders: int) -> float:
    """Crank angle [rad] of the intake TDC of `cylinder` (1-based) in the engine cycle."""
    order = FIRING_ORDER_4 if n_cylinders == 4 else tuple(range(1, n_cylinders + 1))
    return order.index(cylinder) * CYCLE / n_cylinders


def valve_ids(n_cylinders: int = 4, valves_per_cylinder: int = 4) -> list[str]:
    per_kind = max(1, valves_per_cylinder // 2)
    return [f'cyl{c}_{kind}{j}' for c in range(1, n_cylinders + 1)
            for kind in ('intake', 'exhaust') for j in range(1, per_kind + 1)]


def parse_valve_id(valve_id: str) -> tuple[int, str, int]:
    """'cyl3_exhaust2' -> (3, 'exhaust', 2); ValueError on anything else."""
    try:
        cyl, rest = valve_id.split('_', 1)
        c = int(cyl[3:]) if cyl.startswith('cyl') else -1
        kind = 'intake' if rest.startswith('intake') else 'exhaust' if rest.startswith('exhaust') else ''
        j = int(rest[len(kind):])
        if c < 1 or not kind or j < 1:
            raise ValueError
        return c, kind, j
    except (ValueError, IndexError):
        raise ValueError(f'valve_id = {valve_id!r} is invalid: allowed cyl<N>_intake<M> or '
                         f'cyl<N>_exhaust<M>') from None


def wrap(angle: float) -> float:
    return angle % CYCLE


def angle_at(t: float, t0: float, angle0: float, speed: float) -> float:
    """Crank angle at time t extrapolated from (t0, angle0) at constant speed [rad]."""
    return wrap(angle0 + speed * (t - t0))


def angle_error(actual: float, target: float) -> float:
    """actual - target wrapped into (-2 pi, 2 pi] [rad]."""
    d = (actual - target) % CYCLE
    return d - CYCLE if d > CYCLE / 2 else d
