"""A left-arm planner over ROS: the right arm's joints and torques, the hand mirrored in x."""

import os

import numpy as np
import pytest
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, patient_from_parameters
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.ros.conversions import joint_trajectory_to_arrays, path_to_arrays
from rehab_traj_planner.ros.harness import as_overrides, PlannerClient
from rehab_traj_planner.ros.planner_node import PlannerNode

pytestmark = pytest.mark.ros
JOINTS = ('shoulder', 'elbow')
LEFT = patient_from_parameters({**FLEXOR_TIGHTNESS.parameters, 'arm.side': 'left'})


def test_left_plan_is_the_mirrored_right_request_over_ros(session):
    rows = {}
    for patient in (FLEXOR_TIGHTNESS, LEFT):
        namespace = f'/side_{os.getpid()}_{patient.arm.side}'
        session.spin(PlannerNode(context=session.context, namespace=namespace,
                                 parameter_overrides=as_overrides(patient.parameters)))
        client = session.spin(PlannerClient(session.context, namespace=namespace))
        start, goal = (tuple(forward_kinematics(patient.arm, np.array(POSTURES[p])))
                       for p in ('S1', 'T3'))
        response = client.plan(start, goal, duration=0.9)
        assert client.wait_for_count('trajectories', 1) and client.wait_for_count('paths', 1)
        rows[patient.arm.side] = (start, goal, path_to_arrays(response.plan)[1],
                                  path_to_arrays(client.last('paths'))[1],
                                  joint_trajectory_to_arrays(client.last('trajectories'),
                                                             JOINTS))
    right, left = rows['right'], rows['left']
    # The left request is the right one mirrored.
    assert left[0] == pytest.approx((-right[0][0], right[0][1]), abs=1e-15)
    assert left[1] == pytest.approx((-right[1][0], right[1][1]), abs=1e-15)
    # Same joint trajectory and effort (torque) ...
    for a, b in zip(left[4], right[4]):
        assert np.array_equal(a, b)
    # ... and the response path and ~/hand_path mirrored in x.
    for k in (2, 3):
        assert left[k][:, 0] == pytest.approx(-right[k][:, 0], abs=1e-12)
        assert left[k][:, 1] == pytest.approx(right[k][:, 1], abs=1e-12)
