"""
Record plans and ROS 2 messages as ROS 2 bags, written by the ``rosbags`` library.

The bag format is not written by hand here: rclpy serialises each message to
CDR (rclpy.serialization.serialize_message), cut to its exact length (see
BagRecorder._exact_cdr), and rosbags' rosbag2 Writer stores it, with the
message definition and RIHS01 type hash of ROS 2 Jazzy, in MCAP (default, the
Jazzy default storage) or sqlite3 storage (rosbag2 metadata version 9). The
official mcap reader decodes the MCAP files; the format is what ``ros2 bag``,
Foxglove and PlotJuggler open.

* BagRecorder(path) records any rclpy message: ``write(topic, msg, stamp_ns)``,
  or everything a node receives on a topic: ``record(node, topic, msg_type)``.
  It is thread-safe, so executor callbacks can share one recorder: every call
  into the rosbags Writer runs on one thread of the recorder's own (sqlite3
  storage may only be used from the thread that opened it).
* write_plan_bag(path, plan) records one Plan as the planner node publishes
  it: the JointTrajectory (with the assist-as-needed effort) and the hand
  Path.
* read_bag(path) reads a bag back with rosbags' Reader and deserialises
  every message with rosbags' own Jazzy type store (independently of rclpy).
"""

from concurrent.futures import ThreadPoolExecutor
import pathlib
import struct
import threading
import time

from rehab_traj_planner.assist.assistance import robot_feedforward
from rehab_traj_planner.ros.conversions import hand_path_to_path, plan_to_joint_trajectory

PLAN_TRAJECTORY_TOPIC = '/rehab_traj_planner/joint_trajectory'
PLAN_PATH_TOPIC = '/rehab_traj_planner/hand_path'
JOINT_STATES_TOPIC = '/joint_states'
DEFAULT_JOINT_NAMES = ('shoulder', 'elbow')
DEFAULT_FRAME_ID = 'shoulder'
STORAGES = ('mcap', 'sqlite3')
BAG_VERSION = 9            # rosbag2 metadata version written by ROS 2 Jazzy


def _typestore():
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def message_type_name(msg):
    """Return the ROS 2 type name of an rclpy message, e.g. 'nav_msgs/msg/Path'."""
    cls = type(msg)
    parts = cls.__module__.split('.')
    if len(parts) < 2 or parts[1] not in ('msg', 'srv', 'action'):
        raise ValueError(f'{cls.__module__}.{cls.__name__} is not a generated ROS 2 message')
    return f'{parts[0]}/{parts[1]}/{cls.__name__}'


def _qos(latched):
    """Return the offered QoS to store: reliable, keep-last; transient-local if latched."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    unspecified = QosTime(0, 0)
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else 10,
               reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               deadline=unspecified, lifespan=unspecified,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=unspecified,
               avoid_ros_namespace_conventions=False)


class BagRecorder:
    """
    Write rclpy messages into a new ROS 2 bag directory.

    ``path`` must not exist yet (like ``ros2 bag record -o``); ``storage`` is
    'mcap' or 'sqlite3'. Use it as a context manager, or call close(). A
    topic's type and offered QoS are fixed by its first message; ``latched``
    on that first write stores transient-local durability, so ``ros2 bag
    play`` re-publishes it like the planner's latched hand path.
    """

    def __init__(self, path, storage='mcap'):
        """Create the bag directory and open its storage; raise ValueError if it exists."""
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        if storage not in STORAGES:
            raise ValueError(f'bag storage must be one of {", ".join(STORAGES)}, '
                             f'got {storage!r}')
        self.path = pathlib.Path(path)
        if self.path.exists():
            raise ValueError(f'bag directory {self.path} already exists: give a new one')
        self.storage = storage
        self._typestore = _typestore()
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=plugin)
        # rosbags' sqlite3 storage keeps a sqlite3 connection, usable only in the thread
        # that opened it, and record() writes from executor threads: so the Writer is
        # opened, written and closed on this one thread only.
        self._io = ThreadPoolExecutor(max_workers=1, thread_name_prefix='bag-writer')
        try:
            self._on_io(self._writer.open)
        except WriterError as err:
            self._io.shutdown()
            raise ValueError(f'cannot create bag {self.path}: {err}') from None
        self._connections = {}
        self._counts = {}
        self._lock = threading.Lock()
        self._closed = False

    def write(self, topic, msg, stamp_ns, latched=False):
        """Serialise ``msg`` (an rclpy message) and record it on ``topic`` at ``stamp_ns``."""
        from rclpy.serialization import serialize_message
        msgtype = message_type_name(msg)
        stamp_ns = int(stamp_ns)
        if stamp_ns < 0:
            raise ValueError(f'bag timestamps are nanoseconds since the epoch, >= 0, '
                             f'got {stamp_ns}')
        data = self._exact_cdr(serialize_message(msg), msgtype)
        with self._lock:
            if self._closed:
                raise ValueError(f'bag {self.path} is already closed')
            connection = self._connections.get(topic)
            if connection is None:
                connection = self._on_io(
                    self._writer.add_connection, topic, msgtype, typestore=self._typestore,
                    offered_qos_profiles=[_qos(latched)])
                self._connections[topic] = connection
                self._counts[topic] = 0
            elif connection.msgtype != msgtype:
                raise ValueError(f'topic {topic} records {connection.msgtype}, not {msgtype}')
            self._on_io(self._writer.write, connection, stamp_ns, data)
            self._counts[topic] += 1

    def _on_io(self, function, *args, **kwargs):
        """Call ``function`` on the recorder's writer thread; return or raise its result."""
        return self._io.submit(function, *args, **kwargs).result()

    def _exact_cdr(self, data, msgtype):
        """
        Return rclpy's CDR bytes cut to the message's exact length.

        serialize_message (rmw_fastrtps) returns its buffer with 4 to 8 bytes
        after the end of the CDR data, left uninitialised. ROS 2 readers ignore
        them, but rosbags' reader rejects a message with more than 3 bytes of
        padding, and they are stray process memory; so each message is cut at
        the end that rosbags' own deserialiser finds, which also checks that
        the bytes match the Jazzy definition recorded in the bag.
        """
        if msgtype not in self._typestore.fielddefs:
            raise ValueError(f'{msgtype} is not a ROS 2 Jazzy type known to rosbags; '
                             'register its definition to record it')
        msgdef = self._typestore.get_msgdef(msgtype)
        read = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
        try:
            _, end = read(memoryview(data)[4:], 0, msgdef.cls, self._typestore)
        except (IndexError, struct.error, UnicodeDecodeError, ValueError) as err:
            raise ValueError(f'the CDR bytes of a {msgtype} do not match its ROS 2 Jazzy '
                             f'definition: {err}') from None
        return bytes(data[:4 + end])

    def record(self, node, topic, msg_type, qos_profile=10, latched=False, callback=None):
        """
        Subscribe ``node`` to ``topic`` and record every message it receives.

        Each message is stamped with the node's clock on receipt (as ``ros2 bag
        record`` does). ``latched`` also subscribes transient-local (depth 1), to
        receive a latched topic's last message, and stores it so. ``callback``,
        if given, is called with each message once it is recorded (to follow
        the recording). Return the subscription; destroy it (or the node)
        before close().
        """
        if latched:
            from rclpy.qos import DurabilityPolicy, QoSProfile
            qos_profile = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        clock = node.get_clock()

        def on_message(msg):
            try:
                self.write(topic, msg, clock.now().nanoseconds, latched=latched)
            except ValueError as err:
                node.get_logger().warning(f'not recorded on {topic}: {err}',
                                          throttle_duration_sec=5.0)
                return
            if callback is not None:
                callback(msg)
        return node.create_subscription(msg_type, topic, on_message, qos_profile)

    @property
    def counts(self):
        """Return the number of messages recorded per topic so far."""
        with self._lock:
            return dict(self._counts)

    def close(self):
        """Finish the bag: write its index and metadata.yaml. Calling it again does nothing."""
        self._finish(self._writer.close)

    def abort(self):
        """Stop without finishing the bag (after an error)."""
        self._finish(self._writer.abort)

    def _finish(self, how):
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._on_io(how)
            finally:
                self._io.shutdown()

    def __enter__(self):
        """Return the open recorder."""
        return self

    def __exit__(self, exc_type, exc, traceback):
        """Close the bag, or abort it when the block raised."""
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def plan_messages(plan, joint_names=DEFAULT_JOINT_NAMES, frame_id=DEFAULT_FRAME_ID,
                  effort='assist'):
    """
    Return the (JointTrajectory, Path) the planner node publishes for a Plan.

    ``effort`` is 'assist' (the first-trial assist-as-needed robot torque of
    assistance.robot_feedforward, as the node fills it by default), None (no
    effort, for a position-only controller) or an n x 2 array in N m.
    """
    if isinstance(effort, str):
        if effort != 'assist':
            raise ValueError(f"effort must be 'assist', None or an n x 2 array, got {effort!r}")
        effort = robot_feedforward(plan.tau, plan.patient)
    trajectory = plan_to_joint_trajectory(plan, list(joint_names), effort)
    path = hand_path_to_path(plan.t, plan.hand, frame_id)
    return trajectory, path


def write_plan_bag(path, plan, stamp_ns=None, storage='mcap', joint_names=DEFAULT_JOINT_NAMES,
                   frame_id=DEFAULT_FRAME_ID, effort='assist'):
    """
    Write one Plan as a new ROS 2 bag: its JointTrajectory and its hand Path.

    The two messages go on the planner node's topics (PLAN_TRAJECTORY_TOPIC,
    PLAN_PATH_TOPIC, the path latched) at ``stamp_ns`` (default: now, ns since
    the epoch). See plan_messages() for ``effort``. Return the bag's path.
    """
    trajectory, hand_path = plan_messages(plan, joint_names, frame_id, effort)
    stamp_ns = time.time_ns() if stamp_ns is None else int(stamp_ns)
    with BagRecorder(path, storage) as bag:
        bag.write(PLAN_TRAJECTORY_TOPIC, trajectory, stamp_ns)
        bag.write(PLAN_PATH_TOPIC, hand_path, stamp_ns, latched=True)
    return pathlib.Path(path)


def read_bag(path):
    """
    Read every message of a ROS 2 bag with rosbags.

    Return a list of (topic, msgtype, timestamp_ns, message) in time order,
    each message deserialised by rosbags' ROS 2 Jazzy type store (a rosbags
    dataclass, not an rclpy message).
    """
    from rosbags.rosbag2 import Reader
    typestore = _typestore()
    out = []
    with Reader(pathlib.Path(path)) as reader:
        for connection, stamp, raw in reader.messages():
            out.append((connection.topic, connection.msgtype, stamp,
                        typestore.deserialize_cdr(raw, connection.msgtype)))
    return out
