"""The ROS 2 demo, reduced, recording its plans and the mock robot's joint states as a bag."""

import os

import numpy as np
import pytest
from rehab_traj_planner.cli import main
from rehab_traj_planner.model.goals import resolve_goal
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import patient_from_parameters, read_parameter_file
from rehab_traj_planner.model.postures import PAPER_REACHES, POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.ros import bags
from rehab_traj_planner.ros.cli import patient_file

PATIENTS = ('normal', 'flexor_tightness')
REACHES = 2
TRIALS = 2
SETTLE_TIME = 0.3               # the mock robot's default settle_time, s
STATE_PERIOD_NS = 10_000_000    # its default publish_rate, 100 Hz of simulated time


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.mark.ros
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_demo_records_plans_and_joint_states(tmp_path, capsys, storage):
    pytest.importorskip('rclpy')        # the demo runs the two nodes
    pytest.importorskip('rosbags')      # and records them (a pip package, not part of ROS)
    path = tmp_path / 'demo_bag'
    path.mkdir()                        # an empty directory is taken, like a new one
    assert main(['demo', '--patients', *PATIENTS, '--reaches', str(REACHES),
                 '--trials', str(TRIALS), '--no-figures', '--bag', str(path),
                 '--bag-storage', storage]) == 0
    out = capsys.readouterr().out
    assert (path / 'metadata.yaml').is_file()

    # The demo runs in this process, under /demo_PID: the topics by their resolved names.
    ns = f'/demo_{os.getpid()}'
    trajectory_topic = f'{ns}/rehab_traj_planner/joint_trajectory'
    path_topic = f'{ns}/rehab_traj_planner/hand_path'
    states_topic = f'{ns}/joint_states'
    records = bags.read_bag(path)
    assert {topic: kind for topic, kind, _, _ in records} == {
        trajectory_topic: 'trajectory_msgs/msg/JointTrajectory',
        path_topic: 'nav_msgs/msg/Path',
        states_topic: 'sensor_msgs/msg/JointState'}
    stamps = [stamp for _, _, stamp, _ in records]
    assert stamps == sorted(stamps)
    by_topic = {}
    for topic, _, _, msg in records:
        by_topic.setdefault(topic, []).append(msg)

    # One trajectory and one hand path per planned reach: the paper reaches per patient,
    # then the adaptation trials (S1-T3, the last patient).
    reaches = [(name, start, goal) for name in PATIENTS
               for start, goal in PAPER_REACHES[:REACHES]]
    reaches += [(PATIENTS[-1], 'S1', 'T3')] * TRIALS
    trajectories, hand_paths = by_topic[trajectory_topic], by_topic[path_topic]
    assert len(trajectories) == len(hand_paths) == len(reaches)
    patients = {name: patient_from_parameters(read_parameter_file(patient_file(name)))
                for name in PATIENTS}
    for traj, hand_path, (name, start, goal) in zip(trajectories, hand_paths, reaches):
        arm = patients[name].arm
        assert list(traj.joint_names) == ['shoulder', 'elbow']
        final = traj.points[-1]
        assert _ns(final.time_from_start) == round(TABLE5_DURATIONS[start, goal] * 1e9)
        # The request names hand points, so the planner's goal posture is the inverse
        # kinematics of the paper goal's hand point: exactly that, and the paper goal
        # itself to within rounding.
        hands = forward_kinematics(arm, np.array([POSTURES[start], POSTURES[goal]]))
        resolved, moved = resolve_goal(patients[name], hands[1])
        assert moved == 0.0
        assert tuple(final.positions) == tuple(resolved)
        np.testing.assert_allclose(final.positions, POSTURES[goal], rtol=0.0, atol=1e-12)
        assert list(final.velocities) == [0.0, 0.0]
        assert len(hand_path.poses) == len(traj.points)
        last_pose = hand_path.poses[-1].pose.position
        np.testing.assert_allclose([last_pose.x, last_pose.y], hands[1], rtol=0.0, atol=1e-12)

    # The mock robot's joint states: every one of all trials (100 Hz of simulated time,
    # none dropped), in order.
    states = by_topic[states_topic]
    for state in states:
        assert list(state.name) == ['shoulder', 'elbow']
        assert len(state.position) == len(state.velocity) == len(state.effort) == 2
    state_stamps = np.array([_ns(state.header.stamp) for state in states])
    steps = np.diff(state_stamps)
    assert np.all(steps > 0)
    assert np.all(steps <= STATE_PERIOD_NS + 1000)
    executed = sum(TABLE5_DURATIONS[start, goal] + SETTLE_TIME for _, start, goal in reaches)
    assert state_stamps[-1] - state_stamps[0] >= executed * 1e9

    counts = {trajectory_topic: len(trajectories), path_topic: len(hand_paths),
              states_topic: len(states)}
    assert f'bag: {path} ({storage}), {len(records)} messages' in out
    for topic, count in counts.items():
        assert any(line.split()[:2] == [topic, str(count)] for line in out.splitlines())


@pytest.mark.parametrize('make', ['directory', 'file'])
def test_demo_refuses_an_existing_bag(tmp_path, capsys, make):
    path = tmp_path / 'bag'
    if make == 'directory':
        path.mkdir()
        (path / 'metadata.yaml').write_text('')
    else:
        path.write_text('')
    assert main(['demo', '--bag', str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ''
    assert f'bag directory {path} already exists as a non-empty {make}' in captured.err
