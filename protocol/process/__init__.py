"""Process plumbing every swerve process shares.

* :mod:`protocol.process.config`: layered configuration (defaults, TOML,
  flags, ``--set``) into typed dataclasses.
* :mod:`protocol.process.zenoh_settings`: the zenoh session settings.
* :mod:`protocol.process.stats`: the summary statistics (one percentile).
* :mod:`protocol.process.realtime`: ``SCHED_FIFO`` for the 500 Hz loops.
* :mod:`protocol.process.signals`: SIGINT and SIGTERM stop a process cleanly.
"""
