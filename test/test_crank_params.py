"""crank_node's run-time parameters take effect, or are refused with the reason (set_parameters
reported success for mode, lockstep_ecu, stop_after_cycles, ... and changed nothing)."""

import time

from hvts_ros.harness import EngineGraph


def test_run_time_crank_parameters_take_effect_or_are_refused(domain_id):
    with EngineGraph(cylinders=1, valves_per_cylinder=2, domain_id=domain_id) as g:
        g.run_cycles(1, timeout=120)
        (r,) = g.set_params(g.crank, mode='realtime')
        assert not r.successful and "'mode'" in r.reason and 'at start only' in r.reason
        assert g.crank.get_parameter('mode').value == 'lockstep'
        (r,) = g.set_params(g.crank, tick_period=0.001)
        assert not r.successful and "'tick_period'" in r.reason
        # stop_after_cycles set at run time holds the clock at that cycle
        target = g.cycles() + 1
        (r,) = g.set_params(g.crank, stop_after_cycles=target)
        assert r.successful
        g.wait_for(lambda: g.cycles() >= target, timeout=120)
        t_held = g.sim_time()
        g.spin_for(1.0)
        assert g.cycles() == target and g.sim_time() == t_held
        # and 0 lets it run again
        (r,) = g.set_params(g.crank, stop_after_cycles=0)
        assert r.successful
        g.run_cycles(1, timeout=120)
        # lockstep_ecu false: the clock no longer waits for the ECU's reports
        (r,) = g.set_params(g.crank, lockstep_ecu=False)
        assert r.successful and g.crank._waiting_for_ecu() is False
        g.run_cycles(1, timeout=120)


def test_a_crank_waiting_for_a_plant_that_never_comes_says_so(ros_context):
    """It held t = 0 forever with every status ok and no log line."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter

    from hvts_ros.nodes.common import make_executor
    from hvts_ros.nodes.crank_node import GATE_WARN_AFTER, CrankNode
    crank = CrankNode(context=ros_context, parameter_overrides=[Parameter('lockstep_plants', value=2)])
    probe = rclpy.create_node('probe', context=ros_context)
    seen = []
    probe.create_subscription(DiagnosticArray, '/diagnostics', lambda m: seen.extend(m.status), 10)
    ex = make_executor(ros_context)
    ex.add_node(crank)
    ex.add_node(probe)
    try:
        end = time.monotonic() + GATE_WARN_AFTER + 2.5
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        crank.destroy_node()
        probe.destroy_node()
    assert crank.k == 0
    warn = [s for s in seen if s.name == 'hvts/crank_node' and s.level == s.WARN]
    assert warn and 'start gate' in warn[-1].message and '2 of 2 plant(s)' in warn[-1].message, \
        [(s.level, s.message) for s in seen]
