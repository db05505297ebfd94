"""``python -m vsd.sim_drivers.ur_emulator``: run the UR controller emulator."""

import sys

from .cli import main

sys.exit(main())
