"""
The planner as a managed (lifecycle) node: ``managed:=true`` or ``serve --managed``.

Same name, services and topics as planner_node.PlannerNode, driven through
lifecycle_msgs ChangeState/GetState by a lifecycle manager: configure
validates and loads the profile and creates the interfaces (failing that,
the node stays unconfigured and logs the reason); activate opens ~/plan
and the trajectory and path publishers; while inactive ~/plan answers
ERROR "planner inactive" and publishes nothing; cleanup and shutdown
release the publishers, subscriptions and services.
"""

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rehab_traj_planner.ros.planner_node import _Planner, NODE_NAME


class ManagedPlannerNode(_Planner, LifecycleNode):
    """PlannerNode as a lifecycle node: configure, activate, deactivate, cleanup, shutdown."""

    def __init__(self, **kwargs):
        """Create the node, unconfigured; kwargs go to rclpy.lifecycle.LifecycleNode."""
        super().__init__(NODE_NAME, **kwargs)
        self._declare()
        self.configure_error = ''

    def on_configure(self, state):
        """Validate and load the profile and create the interfaces; FAILURE with the reason."""
        try:
            self._load()
        except (ValueError, TypeError) as err:
            self.configure_error = f'configure failed, the node stays unconfigured: {err}'
            self.get_logger().error(self.configure_error)
            with self._lock:
                self._patient = self._settings = None
            return TransitionCallbackReturn.FAILURE
        self.configure_error = ''
        self._open(self.create_lifecycle_publisher)
        self._announce()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Open ~/plan and activate the trajectory and path publishers."""
        result = super().on_activate(state)
        with self._lock:
            self._active = result == TransitionCallbackReturn.SUCCESS
        return result

    def on_deactivate(self, state):
        """Make ~/plan answer ERROR "planner inactive"; publish no trajectory or path."""
        with self._publishing, self._lock:
            self._active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Release the interfaces (not ~/identify, which answers failure while inactive)."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """Release everything, from whichever state."""
        return self.on_cleanup(state)

    def destroy_publisher(self, publisher):
        """Destroy a publisher, lifecycle ones included (they are managed entities)."""
        if publisher in self._managed_entities:
            return self.destroy_lifecycle_publisher(publisher)
        return super().destroy_publisher(publisher)
