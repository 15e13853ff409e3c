"""The folders say what may import what: rclpy only in ros/, no module over 700 lines."""

import ast
from pathlib import Path
import subprocess
import sys

PACKAGE = Path(__file__).resolve().parents[1] / 'rehab_traj_planner'
# Top-level names of the ROS 2 client library and of every message/service package.
ROS_MODULES = {'rclpy', 'rosidl_runtime_py', 'ament_index_python', 'builtin_interfaces',
               'diagnostic_msgs', 'geometry_msgs', 'lifecycle_msgs', 'nav_msgs',
               'rcl_interfaces', 'sensor_msgs', 'std_msgs', 'std_srvs', 'trajectory_msgs'}
# Each subpackage and the subpackages it may import (besides itself); None: anything.
MAY_IMPORT = {
    'model': set(),
    'solvers': {'model'},
    'planning': {'model', 'solvers', 'metrics'},
    'metrics': set(),
    'assist': {'model', 'solvers', 'planning', 'metrics'},
    'ros': None,
    'paper': None,
    'cli': None,
    '__init__': None,
    '__main__': None,
}
MAX_LINES = 700


def _imports(path):
    """Yield every module name a file imports, at any depth (lazy imports included)."""
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module
            if node.module == 'rehab_traj_planner':
                yield from (f'rehab_traj_planner.{alias.name}' for alias in node.names)


def _layer(path):
    parts = path.relative_to(PACKAGE).with_suffix('').parts
    return parts[0]


def _sources():
    return sorted(p for p in PACKAGE.rglob('*.py'))


def test_ros_is_imported_only_in_the_ros_layer():
    offenders = []
    for path in _sources():
        if _layer(path) == 'ros':
            continue
        for name in _imports(path):
            if name.split('.')[0] in ROS_MODULES:
                offenders.append(f'{path.relative_to(PACKAGE)} imports {name}')
    assert offenders == []


def test_imports_never_run_upward():
    offenders = []
    for path in _sources():
        layer = _layer(path)
        allowed = MAY_IMPORT.get(layer, set())
        if allowed is None:
            continue
        for name in _imports(path):
            parts = name.split('.')
            if parts[0] != 'rehab_traj_planner' or len(parts) < 2:
                continue
            target = parts[1]
            if target != layer and target not in allowed:
                offenders.append(f'{path.relative_to(PACKAGE)} imports {name}')
    assert offenders == []


def test_the_boundary_check_sees_a_planted_rclpy_import(tmp_path):
    # The walk must find lazy imports inside functions too, the way ros/cli.py has them.
    planted = tmp_path / 'planted.py'
    planted.write_text('def f():\n    from rclpy.node import Node\n    return Node\n')
    assert 'rclpy.node' in set(_imports(planted))


def test_importing_the_package_loads_no_rclpy():
    code = ('import sys, rehab_traj_planner\n'
            'from rehab_traj_planner import plan_reach, load_patient\n'
            'plan_reach((0.5, 1.0), (0.6, 1.2), 0.5)\n'
            'loaded = sorted(m for m in sys.modules if m.split(".")[0] in %r)\n'
            'print(loaded)\n' % (ROS_MODULES,))
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == '[]'


def test_no_module_is_over_700_lines():
    long = {str(p.relative_to(PACKAGE)): n for p in _sources()
            if (n := len(p.read_text(encoding='utf-8').splitlines())) > MAX_LINES}
    assert long == {}
