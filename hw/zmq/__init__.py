"""The ZeroMQ rig link: wire protocol, reference server, client.

* :mod:`hw.zmq.protocol`: the message schema ``jaxpalp.rig`` v1 (encode / decode, a
  recording's payload). Plain JSON and numpy: it needs no pyzmq.
* :mod:`hw.zmq.server`: :class:`RigServer`, any :class:`hw.rig.Rig` served over a ROUTER
  socket (what a real rig's acquisition program implements).
* :mod:`hw.zmq.client`: :class:`ZmqRig`, the :class:`hw.rig.Rig` on the other end of the
  link (timeouts, retries, watchdog).

pyzmq is an optional dependency (``pip install 'jaxpalp[rig]'``): ``import hw`` and
``import hw.zmq`` do not import it; :mod:`hw.zmq.server` and :mod:`hw.zmq.client` do, and
raise :class:`jaxpalp.extras.MissingExtraError` (naming the ``rig`` extra) without it.
``hw.zmq.ZmqRig`` and ``hw.zmq.RigServer`` are resolved on first access.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from jaxpalp.extras import import_extra

from .protocol import (
    DEFAULT_ENDPOINT,
    REPLY_TYPES,
    REQUEST_TYPES,
    WIRE_SCHEMA,
    WIRE_VERSION,
    WireError,
)

_LAZY = {"ZmqRig": ".client", "RigServer": ".server"}

__all__ = [
    "DEFAULT_ENDPOINT",
    "REPLY_TYPES",
    "REQUEST_TYPES",
    "WIRE_SCHEMA",
    "WIRE_VERSION",
    "RigServer",
    "WireError",
    "ZmqRig",
    "import_pyzmq",
]


def import_pyzmq() -> ModuleType:
    """The ``zmq`` module (pyzmq), or :class:`jaxpalp.extras.MissingExtraError` (an
    ImportError) naming the ``rig`` extra that installs it."""
    return import_extra("zmq", "rig")


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
