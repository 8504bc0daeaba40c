"""Old path of :mod:`hw.zmq.client` (the networked rig); re-exports ZmqRig.

Importing it imports pyzmq (an ImportError naming the ``rig`` extra without it).
"""

from .zmq.client import ZmqRig

__all__ = ["ZmqRig"]
