"""python -m sumo_bev.scenario: see :mod:`sumo_bev.scenario.cli`."""
import sys

from .cli import main

sys.exit(main())
