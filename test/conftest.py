"""Shared fixtures of the ROS tests."""

import pytest
from rehab_traj_planner.ros.harness import RosSession, session_domain_id


@pytest.fixture
def session():
    """Yield a RosSession (own Context and domain) and close it after the test."""
    ros = RosSession(domain_id=session_domain_id())
    yield ros
    ros.close()
