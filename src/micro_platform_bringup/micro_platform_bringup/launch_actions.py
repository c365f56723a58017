"""Launch actions shared by the launch files (imports ``launch``: only for a ROS 2 install, not the core)."""

from __future__ import annotations

from typing import Any

from launch.actions import EmitEvent, LogInfo, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown

__all__ = ['shutdown_on_exit']


def shutdown_on_exit(action: Any, name: str, *, quiet_if_ok: bool = False) -> RegisterEventHandler:
    """End the launch when the process ``action`` (node ``name``) exits.

    The experiment exiting with 0 ends the run ("experiment finished"); any other exit is a node dying
    ("<name> exited with code N"). Both emit ``Shutdown`` with that reason, so every other node is stopped
    and ``ros2 launch`` returns. ``quiet_if_ok``: a clean exit of this node is expected and ends nothing (the
    lockstep simulator ends after its duration; the experiment follows once the last samples are through).
    """
    def on_exit(event: Any, context: Any) -> list[Any]:
        code = event.returncode
        if code == 0 and quiet_if_ok:
            return []
        reason = f'{name} finished' if code == 0 and name == 'experiment' else f'{name} exited with code {code}'
        return [LogInfo(msg=f'{reason}: shutting down the launch'), EmitEvent(event=Shutdown(reason=reason))]

    return RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit))
