"""``python -m deploy.faultproxy``."""

from deploy.faultproxy.cli import main

raise SystemExit(main())
