"""`python -m bathy_lc_ros` = `bathy-lc`."""
import sys

from bathy_lc_ros.cli import main

sys.exit(main())
