"""Plans and ROS 2 messages recorded as ROS 2 bags (rosbags) and read back."""

import math
import threading

import numpy as np
import pytest

# Every test here serialises messages with rclpy and writes or reads bags with rosbags, a
# pip package that a plain ROS 2 workspace does not have: skip the module without either.
pytest.importorskip('rclpy')
pytest.importorskip('rosbags')

from builtin_interfaces.msg import Time  # noqa: E402, I100
from nav_msgs.msg import Path  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rehab_traj_planner import plan_reach  # noqa: E402
from rehab_traj_planner.assist.assistance import robot_feedforward  # noqa: E402
from rehab_traj_planner.cli import main  # noqa: E402
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS  # noqa: E402
from rehab_traj_planner.model.postures import POSTURES  # noqa: E402
from rehab_traj_planner.ros import bags  # noqa: E402
from rosbags.interfaces import QosDurability  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import get_typestore, Stores  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

STAMP = 1_700_000_000_123_456_789


@pytest.fixture(scope='module')
def plan():
    """Plan S1-T1 for the flexor-tightness arm (its effort differs from its torque)."""
    return plan_reach(POSTURES['S1'], POSTURES['T1'], 0.72, patient=FLEXOR_TIGHTNESS)


def _ns(duration):
    return duration.sec * 1_000_000_000 + duration.nanosec


@pytest.mark.parametrize('storage,suffix', [('mcap', '.mcap'), ('sqlite3', '.db3')])
def test_plan_bag_round_trip(tmp_path, plan, storage, suffix):
    path = bags.write_plan_bag(tmp_path / 'bag', plan, stamp_ns=STAMP, storage=storage)
    assert (path / 'metadata.yaml').is_file()
    assert (path / f'bag{suffix}').stat().st_size > 0
    with Reader(path) as reader:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        raw = {c.topic: (stamp, data) for c, stamp, data in reader.messages()}
    assert topics == {bags.PLAN_TRAJECTORY_TOPIC: ('trajectory_msgs/msg/JointTrajectory', 1),
                      bags.PLAN_PATH_TOPIC: ('nav_msgs/msg/Path', 1)}
    assert {stamp for stamp, _ in raw.values()} == {STAMP}

    messages = {topic: msg for topic, _, _, msg in bags.read_bag(path)}
    traj = messages[bags.PLAN_TRAJECTORY_TOPIC]
    n = plan.t.size
    assert list(traj.joint_names) == ['shoulder', 'elbow']
    assert len(traj.points) == n
    positions = np.array([p.positions for p in traj.points])
    velocities = np.array([p.velocities for p in traj.points])
    accelerations = np.array([p.accelerations for p in traj.points])
    effort = np.array([p.effort for p in traj.points])
    np.testing.assert_array_equal(positions, plan.q)
    np.testing.assert_array_equal(velocities, plan.qd)
    assert np.all(velocities[[0, -1]] == 0.0)
    np.testing.assert_array_equal(accelerations, plan.qdd)
    np.testing.assert_array_equal(effort, robot_feedforward(plan.tau, plan.patient))
    stamps = [_ns(p.time_from_start) for p in traj.points]
    assert stamps == [int(round(t * 1e9)) for t in plan.t]
    assert stamps[-1] == int(round(0.72e9))

    path_msg = messages[bags.PLAN_PATH_TOPIC]
    assert path_msg.header.frame_id == 'shoulder'
    hand = np.array([[p.pose.position.x, p.pose.position.y] for p in path_msg.poses])
    np.testing.assert_array_equal(hand, plan.hand)
    assert [_ns(p.header.stamp) for p in path_msg.poses] == stamps

    # The bytes are rclpy's serialisation cut to the exact CDR length (the length rosbags
    # writes for the same message; rclpy leaves alignment padding uninitialised, so the
    # bytes themselves may differ), and rclpy reads them back to the same messages.
    trajectory, hand_path = bags.plan_messages(plan)
    assert deserialize_message(raw[bags.PLAN_TRAJECTORY_TOPIC][1], JointTrajectory) == \
        trajectory
    assert deserialize_message(raw[bags.PLAN_PATH_TOPIC][1], Path) == hand_path
    store = get_typestore(Stores.ROS2_JAZZY)
    for topic, (_, data) in raw.items():
        kind = topics[topic][0]
        assert len(store.serialize_cdr(store.deserialize_cdr(data, kind), kind)) == len(data)


def test_plan_bag_without_effort(tmp_path, plan):
    path = bags.write_plan_bag(tmp_path / 'bag', plan, effort=None, joint_names=('j1', 'j2'),
                               frame_id='base')
    messages = {topic: msg for topic, _, _, msg in bags.read_bag(path)}
    traj = messages[bags.PLAN_TRAJECTORY_TOPIC]
    assert list(traj.joint_names) == ['j1', 'j2']
    assert all(len(p.effort) == 0 for p in traj.points)
    assert messages[bags.PLAN_PATH_TOPIC].header.frame_id == 'base'


def test_recorder_many_messages_and_qos(tmp_path, plan):
    path = tmp_path / 'demo'
    with bags.BagRecorder(path) as bag:
        for i in range(5):
            state = JointState(name=['shoulder', 'elbow'], position=[0.1 * i, 0.2],
                               velocity=[0.0, -0.5 * i])
            state.header.stamp = Time(sec=i, nanosec=500)
            bag.write(bags.JOINT_STATES_TOPIC, state, STAMP + i * 10_000_000)
        trajectory, hand_path = bags.plan_messages(plan)
        bag.write(bags.PLAN_PATH_TOPIC, hand_path, STAMP + 1, latched=True)
        bag.write(bags.PLAN_TRAJECTORY_TOPIC, trajectory, STAMP + 2)
        assert bag.counts == {bags.JOINT_STATES_TOPIC: 5, bags.PLAN_PATH_TOPIC: 1,
                              bags.PLAN_TRAJECTORY_TOPIC: 1}
    with Reader(path) as reader:
        assert reader.message_count == 7
        qos = {c.topic: c.ext.offered_qos_profiles[0].durability for c in reader.connections}
    assert qos[bags.PLAN_PATH_TOPIC] == QosDurability.TRANSIENT_LOCAL
    assert qos[bags.JOINT_STATES_TOPIC] == QosDurability.VOLATILE
    records = bags.read_bag(path)
    assert [stamp for _, _, stamp, _ in records] == sorted(stamp for _, _, stamp, _ in records)
    states = [msg for topic, kind, _, msg in records if topic == bags.JOINT_STATES_TOPIC]
    assert {kind for topic, kind, _, _ in records if topic == bags.JOINT_STATES_TOPIC} == \
        {'sensor_msgs/msg/JointState'}
    assert [s.header.stamp.sec for s in states] == list(range(5))
    assert [list(s.position) for s in states] == [[0.1 * i, 0.2] for i in range(5)]
    assert [s.velocity[1] for s in states] == [-0.5 * i for i in range(5)]


def test_recorder_refuses_misuse(tmp_path):
    existing = tmp_path / 'exists'
    existing.mkdir()
    with pytest.raises(ValueError, match='already exists'):
        bags.BagRecorder(existing)
    with pytest.raises(ValueError, match='storage'):
        bags.BagRecorder(tmp_path / 'x', storage='rosbag1')
    bag = bags.BagRecorder(tmp_path / 'bag')
    bag.write('/a', JointState(), 1)
    with pytest.raises(ValueError, match='records sensor_msgs/msg/JointState'):
        bag.write('/a', Path(), 2)
    with pytest.raises(ValueError, match='nanoseconds'):
        bag.write('/a', JointState(), -1)
    with pytest.raises(ValueError, match='not a generated ROS 2 message'):
        bag.write('/b', object(), 3)
    bag.close()
    bag.close()
    with pytest.raises(ValueError, match='closed'):
        bag.write('/a', JointState(), 4)
    assert bags.read_bag(tmp_path / 'bag')[0][:3] == ('/a', 'sensor_msgs/msg/JointState', 1)


@pytest.mark.parametrize('storage', bags.STORAGES)
def test_recorder_writes_from_other_threads(tmp_path, storage):
    # Executor callbacks write from their own threads; rosbags' sqlite3 connection may
    # only be used in the thread that opened it, so the recorder keeps its own.
    path = tmp_path / 'bag'
    with bags.BagRecorder(path, storage=storage) as bag:
        threads = [threading.Thread(target=bag.write, args=(f'/t{i}', JointState(), STAMP + i))
                   for i in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert bag.counts == {'/t0': 1, '/t1': 1, '/t2': 1}
    assert [record[:3] for record in bags.read_bag(path)] == [
        (f'/t{i}', 'sensor_msgs/msg/JointState', STAMP + i) for i in range(3)]


def test_recorder_aborts_on_error(tmp_path):
    path = tmp_path / 'bag'
    with pytest.raises(RuntimeError):
        with bags.BagRecorder(path) as bag:
            bag.write('/a', JointState(), 1)
            raise RuntimeError('simulated failure')
    assert not (path / 'metadata.yaml').exists()


def test_plan_cli_writes_bag(tmp_path, capsys):
    path = tmp_path / 'cli_bag'
    assert main(['plan', 'S2', 'T2', '--rate', '50', '--bag', str(path)]) == 0
    records = bags.read_bag(path)
    assert [topic for topic, _, _, _ in records] == [bags.PLAN_TRAJECTORY_TOPIC,
                                                     bags.PLAN_PATH_TOPIC]
    traj = records[0][3]
    assert len(traj.points) == int(math.floor(0.72 * 50 + 1e-9)) + 1
    assert main(['plan', 'S2', 'T2', '--bag', str(path)]) == 2
    assert 'already exists' in capsys.readouterr().err


@pytest.mark.ros
def test_recorder_records_live_topics(tmp_path, plan):
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rehab_traj_planner.ros.harness import RosSession, session_domain_id, wait_until

    path = tmp_path / 'live'
    trajectory, hand_path = bags.plan_messages(plan)
    with RosSession(domain_id=session_domain_id(salt=57)) as ros:
        talker = Node('bag_talker', context=ros.context)
        listener = Node('bag_listener', context=ros.context)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        path_pub = talker.create_publisher(Path, bags.PLAN_PATH_TOPIC, latched)
        traj_pub = talker.create_publisher(JointTrajectory, bags.PLAN_TRAJECTORY_TOPIC, 10)
        state_pub = talker.create_publisher(JointState, bags.JOINT_STATES_TOPIC, 10)
        path_pub.publish(hand_path)              # before the recorder subscribes: latched
        seen = []
        with bags.BagRecorder(path) as bag:
            bag.record(listener, bags.PLAN_PATH_TOPIC, Path, latched=True)
            bag.record(listener, bags.PLAN_TRAJECTORY_TOPIC, JointTrajectory)
            bag.record(listener, bags.JOINT_STATES_TOPIC, JointState, callback=seen.append)
            ros.spin(talker)
            ros.spin(listener)
            assert wait_until(lambda: listener.count_publishers(bags.JOINT_STATES_TOPIC) == 1
                              and talker.count_subscribers(bags.JOINT_STATES_TOPIC) == 1)
            assert wait_until(lambda: bag.counts.get(bags.PLAN_PATH_TOPIC) == 1)
            traj_pub.publish(trajectory)
            for i in range(10):
                state_pub.publish(JointState(name=['shoulder', 'elbow'],
                                             position=[0.01 * i, 0.5]))
            assert wait_until(lambda: bag.counts.get(bags.JOINT_STATES_TOPIC) == 10
                              and bag.counts.get(bags.PLAN_TRAJECTORY_TOPIC) == 1)
            assert wait_until(lambda: len(seen) == 10)
            assert [s.position[0] for s in seen] == [0.01 * i for i in range(10)]
            ros.close()
    records = bags.read_bag(path)
    by_topic = {}
    for topic, _, stamp, msg in records:
        by_topic.setdefault(topic, []).append(msg)
        assert stamp > 1_600_000_000 * 10 ** 9            # the node's (wall) clock
    assert len(by_topic[bags.JOINT_STATES_TOPIC]) == 10
    assert [s.position[0] for s in by_topic[bags.JOINT_STATES_TOPIC]] == \
        [0.01 * i for i in range(10)]
    got = by_topic[bags.PLAN_TRAJECTORY_TOPIC][0]
    np.testing.assert_array_equal([p.positions for p in got.points], plan.q)
    poses = by_topic[bags.PLAN_PATH_TOPIC][0].poses
    np.testing.assert_array_equal([[p.pose.position.x, p.pose.position.y] for p in poses],
                                  plan.hand)
