"""run_node, the body of each node's main(), on a stop under a running callback."""

import pytest
import rclpy
from rclpy.node import Node
from rehab_traj_planner.ros.harness import run_node
from std_msgs.msg import String

pytestmark = pytest.mark.ros


class _StopsWhilePublishing(Node):
    """A node whose timer callback is running when the context shuts down, as on Ctrl-C."""

    def __init__(self):
        super().__init__('stops_while_publishing')
        self.pub = self.create_publisher(String, 'chatter', 1)
        self.timer = self.create_timer(0.01, self.tick)

    def tick(self):
        rclpy.shutdown()                 # what the SIGINT handler does, under this callback
        self.pub.publish(String(data='too late'))   # RCLError: the context is invalid


class _Fails(Node):
    def __init__(self):
        super().__init__('fails')
        self.timer = self.create_timer(0.01, self.tick)

    def tick(self):
        raise RuntimeError('a real fault in a callback')


def test_a_stop_under_a_running_callback_exits_cleanly():
    assert run_node(_StopsWhilePublishing, []) == 0
    assert not rclpy.ok()


def test_a_failing_callback_still_fails_the_node():
    with pytest.raises(RuntimeError, match='real fault'):
        run_node(_Fails, [])
    assert not rclpy.ok()                # shut down on the way out
