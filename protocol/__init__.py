"""What the swerve processes share: the RTDE codec, wire schemas, the world, plumbing.

Pure Python on the standard library (and msgpack for the obstacle schema): no
sockets, clocks, numpy or zenoh, so every process can depend on it and tests can
drive it byte by byte. The processes (``robot_emulator``, ``obstacle_feed``,
``controller``) never import each other; what two of them need lives here.

The RTDE codec (UR's Real-Time Data Exchange, and what swerve speaks over it):

* :mod:`protocol.rtde`: sans-I/O RTDE, protocol versions 1 and 2 (framing,
  messages, recipes, the connection state machine); ``docs/protocol.md``.
* :mod:`protocol.command_channel`: the swerve velocity command channel on the
  upper RTDE registers (the register map).
* :mod:`protocol.urscript`: the URScript program that implements that channel
  on a real arm, as text.

Wire schemas (what travels on zenoh):

* :mod:`protocol.obstacles`: the obstacle scene (msgpack), versioned.
* :mod:`protocol.feed_description`: the feed's self-description, answered on
  its queryable.
* :mod:`protocol.keys`: every zenoh key expression.

The world description (robots, scenarios, cells):

* :mod:`protocol.robots`: robot descriptions as data (UR5e, iiwa 7).
* :mod:`protocol.scenario`: a scenario (task and moving obstacles) as data and
  maths, pure functions of scenario time.
* :mod:`protocol.cell`: several arms in one world frame (base poses, arm
  capsule obstacles).
* :mod:`protocol.peer_table`: the other arms of a cell as one arm's processes
  keep them.
* :mod:`protocol.scenario_file`: reads and validates scenario and cell TOML
  files; the files themselves and their format (``FORMAT.md``) are in
  ``protocol/scenarios/``.

Process plumbing:

* :mod:`protocol.config`: layered configuration (defaults, TOML, overrides).
* :mod:`protocol.zenoh_settings`: the zenoh session settings every process
  shares.
* :mod:`protocol.stats`: the summary statistics every process reports.
"""
