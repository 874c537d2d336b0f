"""docs/ros2.md's flow in the virtualenv, run as written there: the nodes from .venv/bin
(what `ros2 run` starts), scripts/ros2_param.py for `ros2 param set` / `describe` and
scripts/bag_info.py for `ros2 bag info`: the speed set at run time is in the bag."""
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / 'docs' / 'ros2.md'


def flow_lines() -> list[str]:
    """The .venv/bin/ lines of the block the doc marks as tested, in order."""
    text = DOC.read_text()
    block = text.split('<!-- test/test_ros2_flow.py runs', 1)[1].split('```', 2)[1]
    return [line.strip() for line in block.splitlines() if line.strip().startswith('.venv/bin/')]


def command(line: str, cfg: str) -> tuple[list[str], bool]:
    """(argv, background) of one doc line, .venv/bin/ this interpreter's bin folder."""
    background = line.endswith('&')
    line = line.rstrip('&').split('  #')[0].replace('$CFG', cfg)
    argv = shlex.split(line)
    argv[0] = str(Path(sys.executable).parent / argv[0].removeprefix('.venv/bin/'))
    return [str(ROOT / a) if a.startswith('scripts/') else a for a in argv], background


@pytest.mark.slow
def test_the_documented_venv_flow_runs_and_records_the_speed_set_at_run_time(domain_id, tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               FASTDDS_BUILTIN_TRANSPORTS='UDPv4', PYTHONPATH=str(ROOT))  # (this tree's hvts_ros)
    lines = flow_lines()
    assert [shlex.split(line)[0].removeprefix('.venv/bin/') for line in lines] == [
        'plant_container', 'ecu_node', 'recorder_node', 'crank_node', 'python', 'python', 'python']
    procs, out = {}, {}
    try:
        for line in lines:
            argv, background = command(line, str(ROOT / 'config' / 'engine.yaml'))
            name = Path(argv[0]).name if Path(argv[0]).name != 'python' else argv[2]
            if background:
                log = open(tmp_path / f'{name}.log', 'wb')
                procs[name] = subprocess.Popen(argv, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=log)
                log.close()
                continue
            if not out:  # the first foreground line: the engine is running (a guard, not a limit)
                end = time.monotonic() + 120.0
                while 'start gate open' not in (tmp_path / 'crank_node.log').read_text():
                    assert time.monotonic() < end and all(p.poll() is None for p in procs.values()), \
                        {n: (tmp_path / f'{n}.log').read_text()[-1000:] for n in procs}
                    time.sleep(0.1)
            if 'bag_info.py' in line:  # the doc's kill line: the recorder last
                time.sleep(1.0)  # (ticks at the new speed)
                for n in ('crank_node', 'ecu_node', 'plant_container', 'recorder_node'):
                    procs[n].send_signal(signal.SIGINT)
                    assert procs[n].wait(timeout=60) == 0, (tmp_path / f'{n}.log').read_text()[-2000:]
            p = subprocess.run(argv, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
            assert p.returncode == 0, (line, p.stdout, p.stderr)
            out[' '.join(argv[1:3])] = p.stdout
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    # no plant missed the ECU's first commands (the lockstep crank would leave it out for 3 s)
    assert 'left out of the lockstep' not in (tmp_path / 'crank_node.log').read_text()
    set_, describe, info = out.values()
    assert set_.strip() == 'Set parameter successful'
    assert 'engine speed set point [rpm]' in describe and 'Max value: 9000.0' in describe, describe
    topics = dict(re.findall(r'^(/\S+)\s+(\S+)', info, re.M))
    assert topics['/crank_state'] == 'hvts_msgs/msg/CrankState' and '/valve_events' in topics, info
    from rosbags.highlevel import AnyReader
    with AnyReader([tmp_path / 'my_run']) as bag:
        conn = [c for c in bag.connections if c.topic == '/crank_state']
        setpoints = [bag.deserialize(raw, c.msgtype).speed_setpoint for c, _, raw in bag.messages(connections=conn)]
    assert setpoints[0] == 3000 * 2 * math.pi / 60 and setpoints[-1] == 5000 * 2 * math.pi / 60
