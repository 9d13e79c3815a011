"""`python -m standup.daemon.cli`: the `standup` command."""

from standup.daemon.cli import main

raise SystemExit(main())
