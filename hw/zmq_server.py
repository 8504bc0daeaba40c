"""Old path of :mod:`hw.zmq.server` (the reference rig server); re-exports RigServer.

Importing it imports pyzmq (an ImportError naming the ``rig`` extra without it).
"""

from .zmq.server import RigServer

__all__ = ["RigServer"]
