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


def ramp_rate(t0: float, speed0: float, t1: float, speed1: float) -> float:
    """The crank's acceleration between two crank states (t0, speed0) and (t1, speed1)
    [rad/s^2]; 0 unless t1 > t0."""
    return (speed1 - speed0) / (t1 - t0) if t1 > t0 else 0.0


def angle_at(t: float, t0: float, angle0: float, speed: float, accel: float = 0.0,
             setpoint: float | None = None) -> float:
    """Crank angle at time t [rad], extrapolated from the crank state (t0, angle0, speed)
    with the crank's speed model (see crank_turn)."""
    return wrap(angle0 + crank_turn(t - t0, speed, accel, speed if setpoint is None else setpoint))


def _ramp_time(speed: float, accel: float, setpoint: float) -> float:
    """How long the speed keeps ramping at accel before it reaches the set point [s]."""
    if accel != 0.0 and (setpoint - speed) * accel > 0.0:
        return (setpoint - speed) / accel
    return 0.0


def crank_turn(tau: float, speed: float, accel: float, setpoint: float) -> float:
    """Angle the crank turns in tau seconds [rad]: the speed ramps at accel [rad/s^2] until it
    reaches the set point [rad/s], then stays there (the crank node's model: a ramp at
    speed_ramp_rpm_per_s toward engine_speed_rpm). For tau < 0 (the past) the ramp is taken
    to have gone on at the same rate."""
    if tau <= 0.0:
        return speed * tau + 0.5 * accel * tau * tau
    tr = _ramp_time(speed, accel, setpoint)
    if tau <= tr:
        return speed * tau + 0.5 * accel * tau * tau
    return speed * tr + 0.5 * accel * tr * tr + (speed + accel * tr) * (tau - tr)


def crank_time_to(dtheta: float, speed: float, accel: float, setpoint: float) -> float:
    """Time [s] for the crank to turn dtheta >= 0 [rad], with crank_turn's speed model
    (speed > 0)."""
    tr = _ramp_time(speed, accel, setpoint)
    turned = speed * tr + 0.5 * accel * tr * tr
    if dtheta <= turned:  # within the ramp: 0.5 a tau^2 + w tau = dtheta (stable root)
        return 2.0 * dtheta / (speed + math.sqrt(max(speed * speed + 2.0 * accel * dtheta, 0.0)))
    return tr + (dtheta - turned) / (speed + accel * tr)


def angle_error(actual: float, target: float) -> float:
    """actual - target wrapped into (-2 pi, 2 pi] [rad]."""
    d = (actual - target) % CYCLE
    return d - CYCLE if d > CYCLE / 2 else d
