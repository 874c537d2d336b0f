"""The package as ROS tooling sees it: package.xml complete and valid for catkin_pkg, the
LICENSE it names, and hvts_ros in the virtualenv's ament index as colcon would put it."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_package_xml_is_valid_and_names_every_dependency():
    from catkin_pkg.package import parse_package
    p = parse_package(str(ROOT / 'package.xml'))
    p.validate()  # raises on a malformed maintainer email, a missing license, ...
    exec_deps = {d.name for d in p.exec_depends}
    test_deps = {d.name for d in p.test_depends}
    for dep in ('rclpy', 'hvts_msgs', 'diagnostic_msgs', 'rosgraph_msgs', 'ament_index_python',
                'python3-numpy', 'python3-numba', 'python3-yaml', 'python3-matplotlib', 'python3-rosbags-pip',
                'sensor_msgs', 'python3-foxglove-sdk-pip'):
        assert dep in exec_deps, dep
    assert 'python3-scipy' in test_deps and 'python3-scipy' not in exec_deps  # the reference solver only
    assert 'python3-websockets' in test_deps  # the live view test's client
    assert p.licenses == ['Apache-2.0'] and p.licenses[0].file == 'LICENSE'
    text = (ROOT / 'LICENSE').read_text()
    assert 'Apache License' in text and 'Version 2.0' in text
    m = p.maintainers[0]
    assert m.email and not m.email.endswith('.example') and 'hvts' in m.email


def test_hvts_ros_is_in_the_venv_ament_index():
    code = ('from ament_index_python.packages import get_package_share_directory, get_packages_with_prefixes\n'
            'import os, sys\n'
            'share = get_package_share_directory("hvts_ros")\n'
            'assert "hvts_ros" in get_packages_with_prefixes()\n'
            'for f in ("package.xml", "config/engine.yaml"):\n'
            '    assert os.path.isfile(os.path.join(share, f)), f\n'
            'print(share)\n')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, AMENT_PREFIX_PATH=sys.prefix), cwd='/')
    assert p.returncode == 0, p.stderr
    assert Path(p.stdout.strip()) == Path(sys.prefix) / 'share' / 'hvts_ros'


def test_the_readme_stays_short():
    """The README is the way in: 250 lines at most, the detail in docs/."""
    from pathlib import Path
    lines = (Path(__file__).resolve().parents[1] / 'README.md').read_text().splitlines()
    assert len(lines) <= 250, len(lines)
