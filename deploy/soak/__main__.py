"""``python -m deploy.soak``."""

from deploy.soak.cli import main

raise SystemExit(main())
