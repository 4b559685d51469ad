"""``python -m sim_backends.ur_emulator``: the same as ``hrc-cell emulator``."""

import sys

from sim_backends.ur_emulator.cli import main

sys.exit(main())
