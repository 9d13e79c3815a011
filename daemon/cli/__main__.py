"""`python -m standup.daemon.cli`: the standup command, as the installed script runs it."""

import sys

from standup.daemon.cli import main

sys.exit(main())
