"""Old path of :mod:`hw.zmq.client` (the networked rig); re-exports ZmqRig.

Importing it imports pyzmq (ImportError with :data:`hw.zmq.PYZMQ_MISSING` without it).
"""

from .zmq.client import ZmqRig

__all__ = ["ZmqRig"]
