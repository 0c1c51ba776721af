"""The emulator's network ports, one handler each, wired by the server.

The server is :mod:`robot_emulator.server`; the ports:

* :mod:`~robot_emulator.ports.rtde`: RTDE on TCP (30004) and UDP.
* :mod:`~robot_emulator.ports.dashboard`: the Dashboard Server (29999).
* :mod:`~robot_emulator.ports.script`: the secondary interface that takes
  URScript programs (30003).
* :mod:`~robot_emulator.ports.base`: what they share: the selector's
  :class:`~robot_emulator.ports.base.Ready` entry, the
  :class:`~robot_emulator.ports.base.TcpPort` interface and the counters.
"""
