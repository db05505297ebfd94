import sys

from vsd.sim_drivers.dynamixel_emulator.cli import main

sys.exit(main())
