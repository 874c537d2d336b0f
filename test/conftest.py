"""Test isolation for real rclpy: a fresh Context and a unique domain id per test,
discovery limited to localhost."""
import itertools
import os
import sys

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

# HVTS_TEST_DOMAIN_BASE: where this run's ids start (two suites run at once on one host,
# e.g. from two worktrees, stay apart when given bases far enough apart)
_domains = itertools.count(int(os.environ.get('HVTS_TEST_DOMAIN_BASE', 10 + (os.getpid() % 50) * 3)))


def next_domain_id() -> int:
    """A domain id of its own (for a module-scoped graph fixture)."""
    return next(_domains) % 101 + 1  # 1..101: higher ids map to ephemeral UDP ports on Linux


@pytest.fixture
def domain_id():
    return next_domain_id()


@pytest.fixture
def ros_context(domain_id):
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


def pytest_collection_modifyitems(items):
    """A test without a unit or graph marker is a graph test if it asks for a domain id or
    a ROS context (it starts nodes), else a unit test."""
    for item in items:
        if item.get_closest_marker('unit') or item.get_closest_marker('graph'):
            continue
        graph = {'domain_id', 'ros_context'} & set(getattr(item, 'fixturenames', ()))
        item.add_marker(pytest.mark.graph if graph else pytest.mark.unit)
