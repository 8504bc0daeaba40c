"""Old path of :mod:`hw.zmq.server` (the reference rig server); re-exports RigServer.

Importing it imports pyzmq (ImportError with :data:`hw.zmq.PYZMQ_MISSING` without it).
"""

from .zmq.server import RigServer

__all__ = ["RigServer"]
