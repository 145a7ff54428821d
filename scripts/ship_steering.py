#!/usr/bin/env python
"""Run one ship-steering campaign of the thesis; see ``--help``."""
import sys

from hrljax.experiments.arguments import run_command
from hrljax.experiments.cli import main

if __name__ == "__main__":
    sys.exit(run_command(main, sys.argv[1:]))
