"""The README documents every parameter the nodes declare."""

from pathlib import Path

import pytest
from rehab_traj_planner.model.patient import PARAMETERS

README = (Path(__file__).resolve().parents[1] / 'README.md').read_text(encoding='utf-8')


def node_parameter_names():
    pytest.importorskip('rclpy')
    from rehab_traj_planner.ros.identification import IDENTIFY_PARAMETERS as IDENTIFY
    from rehab_traj_planner.ros.mock_robot_node import NODE_PARAMETERS as MOCK
    from rehab_traj_planner.ros.planner_node import NODE_PARAMETERS as PLANNER
    return sorted(set(PLANNER) | set(MOCK) | set(IDENTIFY))


def test_every_patient_parameter_is_documented():
    missing = [p.name for p in PARAMETERS if f'| `{p.name}` |' not in README]
    assert not missing


def test_every_node_parameter_is_documented():
    missing = [name for name in node_parameter_names() if f'| `{name}` |' not in README]
    assert not missing
