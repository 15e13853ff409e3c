"""Entry point of ``python -m rehab_traj_planner``."""

import sys

from rehab_traj_planner.cli import main

sys.exit(main())
