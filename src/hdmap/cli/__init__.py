"""The ``hdmap`` command: :mod:`hdmap.cli.main` holds the app and the bundle commands
(inspect, validate, poses) and registers each command group, one module per group (``demo``,
``eval``, ``map``, ``models``, ``service``, ``sim``, ``viewer``), each with a
``register(app)``. The only face that imports the lab (``hdmap.lab``)."""

from hdmap.cli.main import app, main

__all__ = ["app", "main"]
