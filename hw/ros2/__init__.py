"""jaxpalp on ROS 2: its message package, run logs as ROS 2 MCAP, and a rig over ROS 2.

* :mod:`hw.ros2.msgs`: the ``jaxpalp_msgs`` interface package (shipped beside this module)
  and the standard message definitions jaxpalp writes;
* :mod:`hw.ros2.export`: a run log as an MCAP file of CDR-encoded ROS 2 messages
  (``jaxpalp export LOGDIR --mcap OUT.mcap --encoding ros2``; the ``ros2`` extra,
  mcap-ros2-support).
"""
