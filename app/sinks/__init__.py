"""Consumers of processed frames. Each runs in its own thread behind a bounded drop-oldest queue."""

from cabletrack.app.sinks.base import QueuedSink

__all__ = ["QueuedSink"]
