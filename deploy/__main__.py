"""``python -m deploy``: the main job (:mod:`deploy.run`), as ``swerve run``."""

from deploy.run import main

raise SystemExit(main())
