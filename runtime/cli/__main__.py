"""`python -m runtime.cli`: the `hrc-cell` command line without the installed script."""

import sys

from runtime.cli import main

sys.exit(main())
