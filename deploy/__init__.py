"""Everything that runs the swerve processes together, from outside them.

* The main job (``python -m deploy``, :mod:`deploy.launcher`) and the ``swerve``
  command (:mod:`deploy.cli`).
* Experiments built on it: the two-arm cell (:mod:`deploy.cell`), the strategy
  comparison (:mod:`deploy.compare`), the paper's Table 2 (:mod:`deploy.paper`)
  and the plots of every run (:mod:`deploy.plots`).
* Reliability tools: the soak (:mod:`deploy.soak`) with its stall probe
  (:mod:`deploy.stallprobe`), the fault proxy (:mod:`deploy.faultproxy`,
  :mod:`deploy.faultmodel`) and the fault matrix (:mod:`deploy.faults`).
* Access: the zenoh certificate and access-control generator
  (:mod:`deploy.zenoh_secure`).
* Configuration files: ``config/*.toml`` and ``zenoh/*.json5``.

It starts the processes through their command lines and imports none of their
internals (an import-linter contract).
"""
