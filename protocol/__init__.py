"""What the swerve processes share: the RTDE codec, wire schemas, the world, plumbing.

Pure Python on the standard library (and msgpack for the obstacle schema): no
sockets, clocks, numpy or zenoh, so every process can depend on it and tests can
drive it byte by byte. The processes (``robot_emulator``, ``obstacle_feed``,
``controller``) never import each other; what two of them need lives here. One
folder per concern:

``rtde/``: the RTDE codec (UR's Real-Time Data Exchange) and what swerve speaks
over it.

* :mod:`protocol.rtde`: sans-I/O RTDE, protocol versions 1 and 2 (framing,
  messages, recipes, the connection state machine); ``docs/protocol.md``.
* :mod:`protocol.rtde.command_channel`: the swerve velocity command channel on
  the upper RTDE registers (the register map).
* :mod:`protocol.rtde.urscript`: the URScript program that implements that
  channel on a real arm, as text.
* :mod:`protocol.rtde.robot_status`: UR's robot mode, safety mode and runtime
  state enums, as the arm reports them.

``wire/``: the schemas of what travels on zenoh (:mod:`protocol.wire.obstacles`,
:mod:`protocol.wire.feed_description`, :mod:`protocol.wire.keys`).

``world/``: robots, scenarios and cells as data and pure maths
(:mod:`protocol.world.robots`, :mod:`protocol.world.scenario`,
:mod:`protocol.world.cell`, :mod:`protocol.world.peer_table`), the one reader of
scenario and cell files (:mod:`protocol.world.scenario_file`) and the shipped
files with their format (``world/scenarios/FORMAT.md``).

``process/``: plumbing every process shares: layered typed configuration
(:mod:`protocol.process.config`), zenoh session settings
(:mod:`protocol.process.zenoh_settings`), the one percentile
(:mod:`protocol.process.stats`), real-time scheduling
(:mod:`protocol.process.realtime`) and stop signals
(:mod:`protocol.process.signals`).
"""
