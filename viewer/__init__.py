"""The live view: a browser page of what the controllers and the feed publish.

A process of its own (``python -m viewer``, ``swerve view``): it subscribes to
the feed's obstacle scene and the controllers' debug/status frames on zenoh
(:mod:`protocol.wire.debug`) and draws them with viser
(:mod:`viewer.scene`). It never runs inside a control loop.
"""
