"""
Managed nodes: every lhd_smpc node is an ``rclpy.lifecycle`` node (:class:`ManagedNode`).

Its parameters are declared and validated when it is created (a bad value refuses to start), its
publishers are lifecycle publishers, and its subscriptions and working timers exist only while
it is active. ``autostart`` (default true) configures and activates it at once, so ``ros2 run``
just works; a lifecycle manager (``bringup``, ``ros2 lifecycle set``, Nav2's
lifecycle_manager) starts it with ``autostart: false`` and drives the transitions through the
standard ``~/change_state`` and ``~/get_state`` services. ``/diagnostics`` is published in every
state (the status says ``inactive``).
"""

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn


class ManagedNode(LifecycleNode):
    """
    A lifecycle node whose subscriptions and working timers exist only while it is active.

    A subclass declares its parameters (with :data:`LIFECYCLE_PARAMETERS`) and creates its
    lifecycle publishers and status timers in ``__init__``, then calls :meth:`start`. It
    implements ``_activate()`` (create its subscriptions and timers with
    :meth:`managed_subscription` and :meth:`managed_timer`, publish what a new subscriber needs)
    and may implement ``_deactivate()`` (a last message while the publishers are still enabled);
    the managed subscriptions and timers are destroyed after it.
    """

    def __init__(self, node_name, **kwargs):
        super().__init__(node_name, **kwargs)
        self.active = False
        self._managed = []  # subscriptions and timers of the active state

    def destroy_node(self):
        """
        Destroy the node and its lifecycle state machine.

        rclpy's ``LifecycleNode`` leaves its state machine, which holds the node's handle, to the
        garbage collector: until a cycle collection the node and its DDS participant stay alive
        (with the participant's threads and discovery traffic), so a process that creates and
        destroys managed nodes would accumulate them.
        """
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()

    def start(self):
        """Configure and activate now when ``autostart`` is set (end of ``__init__``)."""
        if self.get_parameter('autostart').value:
            self.trigger_configure()
            self.trigger_activate()

    def managed_subscription(self, *args, **kwargs):
        """Create a subscription that is destroyed when the node is deactivated."""
        subscription = self.create_subscription(*args, **kwargs)
        self._managed.append(subscription)
        return subscription

    def managed_timer(self, *args, **kwargs):
        """Create a timer that is destroyed when the node is deactivated."""
        timer = self.create_timer(*args, **kwargs)
        self._managed.append(timer)
        return timer

    def destroy_managed(self, entity):
        """Destroy a subscription or timer of the active state before the deactivation."""
        if entity in self._managed:
            self._managed.remove(entity)
        if hasattr(entity, 'cancel'):
            self.destroy_timer(entity)
        else:
            self.destroy_subscription(entity)

    def _activate(self):
        """Create the subscriptions and timers of the active state."""

    def _deactivate(self):
        """Send what must go out before the publishers are disabled."""

    def on_activate(self, state):
        """Enable the lifecycle publishers, then start the inputs and timers."""
        result = super().on_activate(state)
        if result == TransitionCallbackReturn.SUCCESS:
            self.active = True
            self._activate()
            self.get_logger().info('active')
        return result

    def on_deactivate(self, state):
        """Stop the inputs and timers, then disable the lifecycle publishers."""
        self._stop()
        self.get_logger().info('inactive')
        return super().on_deactivate(state)

    def on_shutdown(self, state):
        """Stop as a deactivation does when shut down from the active state."""
        self._stop()
        return super().on_shutdown(state)

    def _stop(self):
        if not self.active:
            return
        self._deactivate()
        self.active = False
        for entity in list(self._managed):
            self.destroy_managed(entity)
