"""Managed (lifecycle) nodes, as nav2 and ros2_control run theirs: rclpy's lifecycle state machine
and its standard services (~/change_state, ~/get_state, ~/get_available_states,
~/get_available_transitions, ~/transition_event), plus what our nodes share:

- `autostart` (parameter, default true): configure and activate at start, so a node run alone or
  respawned by the launcher comes up active. False: configure only, so the node is ready
  (checkpoint loaded, planner warm) but inactive until `rvt-ros lifecycle NODE activate`; a profile
  asks for that with `active: false` on the node.
- A transition the current state does not have (activate while unconfigured, configure twice) is
  answered with success false and a logged reason; rclpy would raise, and the node would die.
- `lifecycle_state()`: "unconfigured" | "inactive" | "active" | "finalized", or the transition
  under way ("configuring", ...): what /rvt/status, /executor/status and /diagnostics report.
- `transitioned()`: called after every transition, done or refused (a node publishes its status).

A subclass overrides on_configure / on_activate / on_deactivate / on_cleanup and returns
TransitionCallbackReturn.SUCCESS or FAILURE; it calls `self.autostart()` at the end of __init__.
"""
from __future__ import annotations

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

__all__ = ["ManagedNode", "TransitionCallbackReturn", "SUCCESS", "FAILURE"]

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class ManagedNode(LifecycleNode):
    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.declare_parameter("autostart", True)
        self.transition_refused: str | None = None  # the last refused transition, for diagnostics

    def lifecycle_state(self) -> str:
        return self._state_machine.current_state[1]

    def transitioned(self) -> None:
        """After a transition (done, failed or refused): a subclass publishes its new state."""

    def autostart(self) -> None:
        """Configure, then activate unless the autostart parameter is false (logs a failure)."""
        try:
            if self.trigger_configure() != SUCCESS:
                self.get_logger().error(f"configure failed: staying unconfigured (`rvt-ros lifecycle {self.get_name()} configure` to retry)")
                return
            if not self.get_parameter("autostart").value:
                self.get_logger().info(f"autostart false: inactive until `rvt-ros lifecycle {self.get_name()} activate`")
                return
            if self.trigger_activate() != SUCCESS:
                self.get_logger().error("activate failed: staying inactive")
        finally:
            self.transitioned()

    def _allowed(self, transition_id: int, label: str) -> bool:
        available = self._state_machine.available_transitions
        return any((label and t[1] == label) or (not label and t[0] == transition_id) for t in available)

    # rclpy's handler of ~/change_state, by its private name (it binds self.__on_change_state):
    # refuse a transition the state does not have instead of raising from the service callback.
    def _LifecycleNodeMixin__on_change_state(self, request, response):
        transition = request.transition
        if not self._allowed(transition.id, transition.label):
            state = self.lifecycle_state()
            options = [t[1] for t in self._state_machine.available_transitions]
            self.transition_refused = f"transition {transition.label or transition.id!r} refused in state {state!r} (allowed: {options})"
            self.get_logger().warning(self.transition_refused)
            response.success = False
            self.transitioned()
            return response
        try:
            return super()._LifecycleNodeMixin__on_change_state(request, response)
        except _rclpy.RCLError as e:  # raced another transition
            self.transition_refused = f"transition {transition.label or transition.id!r} failed: {e}"
            self.get_logger().warning(self.transition_refused)
            response.success = False
            return response
        finally:
            self.transitioned()
