"""The obstacle feed: plays a scenario's obstacles over Eclipse Zenoh.

``python -m obstacle_feed --scenario case2`` samples
:meth:`protocol.world.scenario.Scenario.obstacles_at` on the shared scenario clock and
publishes :class:`protocol.wire.obstacles.Scene` messages on
:func:`protocol.wire.keys.scene_key`, with a liveliness token and a describe
queryable beside them. The pure parts (scenario, schema, keys) live in
:mod:`protocol`; this package is the process shell and the zenoh I/O.
"""
