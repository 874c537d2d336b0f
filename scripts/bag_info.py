"""`ros2 bag info BAG` in the virtualenv: the bag's duration (its log times: sim time by
default), its message count, and each topic with its type and count, read with rosbags (which
takes the message definitions from the bag itself).

    .venv/bin/python scripts/bag_info.py my_run
"""
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader

with AnyReader([Path(sys.argv[1])]) as bag:
    print(f'duration {bag.duration * 1e-9:.3f} s, {bag.message_count} messages')
    for c in sorted(bag.connections, key=lambda c: c.topic):
        print(f'{c.topic:40s} {c.msgtype:40s} {c.msgcount}')
