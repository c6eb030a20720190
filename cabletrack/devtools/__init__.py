"""Measurement and load tools for the live service: ``cabletrack bench-live`` and ``cabletrack stress``.

They start ``cabletrack serve`` in a child process and drive it over loopback; the service
itself never imports them.
"""
