"""The web page, served at ``/`` (package data: read through ``importlib.resources``)."""
