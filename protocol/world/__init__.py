"""The world description: robots, scenarios and cells, as data and pure maths.

* :mod:`protocol.world.robots`: robot descriptions (UR5e, iiwa 7).
* :mod:`protocol.world.scenario`: a scenario (task and moving obstacles), pure
  functions of scenario time.
* :mod:`protocol.world.cell`: several arms in one world frame.
* :mod:`protocol.world.peer_table`: the other arms of a cell as one arm's
  processes keep them.
* :mod:`protocol.world.scenario_file`: reads and validates scenario and cell
  TOML files; the shipped files and their format (``FORMAT.md``) are in
  ``protocol/world/scenarios/``.
"""
