"""`ros2 param set` and `ros2 param describe` in the virtualenv, which has rclpy but no ros2
command:

    .venv/bin/python scripts/ros2_param.py set /crank_node engine_speed_rpm 5000.0
    .venv/bin/python scripts/ros2_param.py describe /crank_node engine_speed_rpm

set: VALUE is read as YAML, as ros2 param set reads it (5000.0 a double, 3 an integer, true a
bool); prints the node's answer as ros2 param set does; exit code 0 when set, 1 when the node
refused it (its reason printed). describe: the parameter's description (with its unit), type,
read-only flag and range. Exit code 2 when no such node answers within 10 s. ROS_DOMAIN_ID
and ROS_AUTOMATIC_DISCOVERY_RANGE come from the environment, as for every node.
"""
import sys

import rclpy
import yaml
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

USAGE = 'usage: ros2_param.py set NODE NAME VALUE | describe NODE NAME'


def main(argv) -> int:
    if not ((len(argv) == 4 and argv[0] == 'set') or (len(argv) == 3 and argv[0] == 'describe')):
        print(USAGE, file=sys.stderr)
        return 2
    verb, node_name, name = argv[:3]
    rclpy.init()
    node = rclpy.create_node('ros2_param')
    try:
        client = AsyncParameterClient(node, node_name)
        if not client.wait_for_services(timeout_sec=10.0):
            print(f'ros2_param: no node {node_name} answers (its parameter services)', file=sys.stderr)
            return 2
        if verb == 'set':
            future = client.set_parameters([Parameter(name, value=yaml.safe_load(argv[3]))])
            rclpy.spin_until_future_complete(node, future)
            (result,) = future.result().results
            print('Set parameter successful' if result.successful else f'Setting parameter failed: {result.reason}')
            return 0 if result.successful else 1
        future = client.describe_parameters([name])
        rclpy.spin_until_future_complete(node, future)
        (d,) = future.result().descriptors
        print(f'Parameter name: {d.name}\n  Type: {Parameter.Type(d.type).name.lower()}\n'
              f'  Description: {d.description}\n  Read only: {str(d.read_only).lower()}')
        for r in list(d.floating_point_range) + list(d.integer_range):
            print(f'  Min value: {r.from_value}\n  Max value: {r.to_value}')
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
