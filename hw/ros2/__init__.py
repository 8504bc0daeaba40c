"""jaxpalp on ROS 2: its message package, run logs as ROS 2 MCAP, and a rig over ROS 2.

* :mod:`hw.ros2.msgs`: the ``jaxpalp_msgs`` interface package (shipped beside this module)
  and the standard message definitions jaxpalp writes;
* :mod:`hw.ros2.export`: a run log as an MCAP file of CDR-encoded ROS 2 messages
  (``jaxpalp export LOGDIR --mcap OUT.mcap --encoding ros2``; the ``ros2`` extra,
  mcap-ros2-support);
* :mod:`hw.ros2.interface`: the rig interface's names and the conversions between
  ``jaxpalp_msgs`` and :mod:`hw.rig` (no rclpy needed);
* :mod:`hw.ros2.client`: :class:`Ros2Rig`, a :class:`hw.rig.Rig` over ROS 2, and
  :mod:`hw.ros2.node`: :class:`RigNode`, the reference rig node (any Rig, a SimRig by
  default). Both need rclpy (the ``ros2-rig`` extra, or a ROS 2 install) and the built
  ``jaxpalp_msgs`` package (:func:`import_rclpy` names what is missing).
"""

from __future__ import annotations

import importlib
from types import ModuleType

from jaxpalp.extras import MissingExtraError, import_extra

_LAZY = {"Ros2Rig": ".client", "RigNode": ".node"}

__all__ = ["RigNode", "Ros2Rig", "import_rclpy"]

#: How to build jaxpalp_msgs for rclpy, named by the error when it is missing.
BUILD_HINT = ("build it once into this environment with tools/build_jaxpalp_msgs.sh (CMake "
              "and a C compiler; docs/ros2.md), or with colcon in a ROS 2 workspace")


def import_rclpy() -> ModuleType:
    """The ``rclpy`` module, once ``jaxpalp_msgs``' Python type support imports too.

    Raises:
        MissingExtraError: rclpy is not installed (naming the ``ros2-rig`` extra), or
            ``jaxpalp_msgs`` is not built for it (saying how to build it).
    """
    rclpy = import_extra("rclpy", "ros2-rig")
    try:
        importlib.import_module("jaxpalp_msgs.action")
    except ImportError as e:
        raise MissingExtraError(
            f"jaxpalp_msgs (the rig's ROS 2 messages) is not built for this Python "
            f"({type(e).__name__}: {e}): {BUILD_HINT}", name="jaxpalp_msgs") from e
    return rclpy


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
