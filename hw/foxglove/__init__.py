"""A run log published live to Foxglove: the Foxglove SDK's WebSocket server (the
``foxglove`` extra, foxglove-sdk) fed by a follower of the log (:mod:`hw.foxglove.server`),
and the Foxglove layout that shows it (``hw/foxglove/layout.json``)."""

from .server import DEFAULT_PORT, LAYOUT_FILE, TOPICS, FoxgloveServer, check_host

__all__ = ["DEFAULT_PORT", "LAYOUT_FILE", "TOPICS", "FoxgloveServer", "check_host"]
