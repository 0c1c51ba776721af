"""Deployment of the swerve processes: start them, run experiments, report.

``deploy`` starts the processes with ``python -m <package>`` and imports none
of their insides. Every tool is ``python -m deploy.<tool>`` and ``swerve
<command>`` (:mod:`deploy.cli`).

Running the loop:
    :mod:`deploy.run`: one scenario end to end (``python -m deploy``,
    ``swerve run``), on :mod:`deploy.launcher`, which starts emulator, feed and
    controller and merges their summaries; :mod:`deploy.cell`: several arms in
    one cell; :mod:`deploy.plots`: the run's figures; :mod:`deploy.rundir`:
    run directories and ``latest``; :mod:`deploy.ports`: the ports a launcher
    hands out (below the kernel's ephemeral range).

Experiments:
    :mod:`deploy.compare` (every strategy on the comparison set),
    :mod:`deploy.paper` (the paper's Table 2), :mod:`deploy.soak` (minutes
    beside :mod:`deploy.stallprobe`), :mod:`deploy.faults` (a fault matrix
    through :mod:`deploy.faultproxy`).

Configuration and security:
    ``deploy/config/*.toml`` (deployment files), ``deploy/zenoh/*.json5``
    (zenoh templates), :mod:`deploy.zenoh_secure` (``swerve certs``: mutual
    TLS and access control).
"""
