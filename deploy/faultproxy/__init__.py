"""A fault-injecting TCP/UDP proxy for loopback: delay, jitter, loss and stalls.

``python -m deploy.faultproxy --listen 127.0.0.1:PORT --target 127.0.0.1:PORT``
(``swerve faultproxy``) sits between a client (the controller) and a target
(the emulator or a robot) where the kernel offers no netem.

Modules: :mod:`~deploy.faultproxy.model` (what happens to each unit; pure),
:mod:`~deploy.faultproxy.engine` (the sockets and the clock: :class:`FaultProxy`)
and :mod:`~deploy.faultproxy.cli` (the command line).
"""

from deploy.faultproxy.cli import main
from deploy.faultproxy.engine import DIRECTIONS, FaultProxy, ProxyError

__all__ = ["DIRECTIONS", "FaultProxy", "ProxyError", "main"]
