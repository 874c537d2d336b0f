"""What one message costs its publisher and each subscriber: rclpy and Fast DDS on loopback, a
SolenoidCommand published to N reliable subscribers, each in a process of its own.

Run: .venv/bin/python benchmarks/bench_message.py [--subscribers 1 2 3] [--rate 1000] [--burst 1 16]
     [--take typed raw taken] [--publish typed raw]

The publisher sends --rate messages a second for 5 s, --burst at a time with a sleep between
(1: one message per wake-up, as a node that reacts to each clock tick; 16: back to back), each
a SolenoidCommand built for it (--publish typed) or its bytes from cdr.RawWriter published raw
(--publish raw, as the ECU sends its commands), and prints its process CPU time per message,
the sleeping loop's own CPU taken off. Each subscriber
spins rclpy's EventsExecutor as the nodes do (nodes/common.run_node) and takes the messages
typed (rclpy deserializes each into a SolenoidCommand) or raw (raw=True: the CDR bytes, read by
cdr.RawReader, as the ECU and the plants' crank subscription take theirs) or taken
(nodes.common.TakenReaders: every 50 ms what came meanwhile, read by cdr.RawReader, as the
recorder and the bench's observer take theirs); it prints its process CPU per message taken
(its idle spinning included, which is small). Both use the nodes' Fast DDS profile (hvts_ros/fastdds_profiles.xml). Every node of the
engine pays about this per message it sends and takes in: with the engine's message rates it
sets the floor of each process's CPU in real time (docs/performance.md). Nothing is asserted;
the figures move with the machine's load.
"""
from __future__ import annotations

import argparse
import itertools
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def subscriber(seconds: float, take: str = 'typed') -> None:
    """Take the messages for `seconds`; print the process CPU per message [s] from the first to the last."""
    import rclpy
    from hvts_msgs.msg import SolenoidCommand
    sys.path.insert(0, os.path.dirname(HERE))
    from hvts_ros.nodes.common import make_executor
    from hvts_ros.cdr import RawReader
    rclpy.init()
    node = rclpy.create_node(f'bench_message_sub_{os.getpid()}')
    got = [0, 0.0, 0.0]  # messages, CPU at the first, CPU at the last [s]
    read = RawReader(SolenoidCommand)

    def on_message(m):
        if take in ('raw', 'taken'):
            read(m)
        got[0] += 1
        got[2] = time.process_time()
        if got[0] == 1:
            got[1] = got[2]
    if take == 'taken':  # the recorder's and the observer's way: every 50 ms, what came meanwhile
        from hvts_ros.nodes.common import TakenReaders
        readers = TakenReaders(node)
        readers.add(SolenoidCommand, 'bench_message', _qos(), None)
        node.create_timer(0.05, lambda: [on_message(m) for _, _, m in readers.take()])
    else:
        node.create_subscription(SolenoidCommand, 'bench_message', on_message, _qos(), raw=take == 'raw')
    executor = make_executor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    print((got[2] - got[1]) / max(got[0] - 1, 1), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def publisher(n_subs: int, rate: float, burst: int, how: str = 'typed') -> float:
    """CPU seconds per message; how: typed (a SolenoidCommand built and published per message, as
    a node fills one) or raw (its CDR bytes from cdr.RawWriter, published raw, as the ECU does)."""
    import rclpy
    from hvts_msgs.msg import SolenoidCommand
    sys.path.insert(0, os.path.dirname(HERE))
    from hvts_ros.cdr import RawWriter
    write = RawWriter(SolenoidCommand)
    rclpy.init()
    node = rclpy.create_node('bench_message_pub')
    pub = node.create_publisher(SolenoidCommand, 'bench_message', _qos())
    end = time.monotonic() + 30.0
    while pub.get_subscription_count() < n_subs and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    time.sleep(1.0)
    n = int(rate * 5.0) // burst
    seq = 0
    c0 = time.process_time()
    for i in range(n):
        for _ in range(burst):
            seq += 1
            if how == 'raw':
                pub.publish(write((1, 5000, ''), 'cyl1_intake1', 1, 1.0, seq, 5, 2, 0.5, 0.0, 0))
            else:
                m = SolenoidCommand(valve_id='cyl1_intake1', command=1, execution_time=1.0, sequence=seq, ecu_epoch=5,
                                    cycle=2, target_angle=0.5, target_lift=0.0, supersedes=0)
                m.header.stamp.sec, m.header.stamp.nanosec = 1, 5000
                pub.publish(m)
        time.sleep(burst / rate)
    cpu = time.process_time() - c0
    c1 = time.process_time()
    for i in range(n):
        time.sleep(burst / rate)
    idle = time.process_time() - c1
    node.destroy_node()
    rclpy.try_shutdown()
    return (cpu - idle) / (n * burst)


def main() -> int:
    ap = argparse.ArgumentParser(description=' '.join(__doc__.split('\n\n')[0].split()))
    ap.add_argument('--subscribers', type=int, nargs='+', default=[1, 2, 3], help='subscriber processes (default: 1 2 3)')
    ap.add_argument('--rate', type=float, default=1000.0, help='messages per second (default: 1000)')
    ap.add_argument('--burst', type=int, nargs='+', default=[1, 16], help='messages per wake-up (default: 1 16)')
    ap.add_argument('--take', nargs='+', default=['typed', 'raw'], choices=['typed', 'raw', 'taken'],
                    help="how the subscribers take the messages: typed, raw (a callback each), taken "
                         "(nodes.common.TakenReaders every 50 ms) (default: typed raw)")
    ap.add_argument('--publish', nargs='+', default=['typed'], choices=['typed', 'raw'],
                    help='how the publisher sends: a message built per send, or its bytes from cdr.RawWriter '
                         '(default: typed)')
    ap.add_argument('--domain-id', type=int, default=93, help='ROS domain (default: 93)')
    ap.add_argument('--role', default='main', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role in ('typed', 'raw', 'taken'):
        subscriber(12.0, args.role)
        return 0
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id))
    sys.path.insert(0, os.path.dirname(HERE))
    from hvts_ros.dds import use_profiles
    use_profiles(env)  # the transports and socket buffers of the nodes (hvts_ros/fastdds_profiles.xml)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update(env)
    print(f'{"subscribers":>11s} {"burst":>5s} {"take":>5s} {"publish":>7s} {"publisher CPU per message [us]":>31s} '
          f'{"subscriber CPU per message [us]":>32s}')
    for n_subs, burst, take, how in itertools.product(args.subscribers, args.burst, args.take, args.publish):
        subs = [subprocess.Popen([sys.executable, __file__, '--role', take], env=env, stdout=subprocess.PIPE,
                                 text=True) for _ in range(n_subs)]
        try:
            code = (f'import sys; sys.path.insert(0, {HERE!r}); import bench_message as b; '
                    f'print(b.publisher({n_subs}, {args.rate}, {burst}, {how!r}))')
            per = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                                 check=True).stdout.split()[-1]
        finally:
            taken = [float(p.communicate()[0].split()[-1]) for p in subs]
        print(f'{n_subs:11d} {burst:5d} {take:>5s} {how:>7s} {1e6 * float(per):31.1f} '
              f'{1e6 * sum(taken) / len(taken):32.1f}', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
