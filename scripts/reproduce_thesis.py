#!/usr/bin/env python
"""Reproduce the thesis's chapter 5 (every ship-steering campaign, figures, REPORT.md); see ``--help``."""
import sys

from hrljax.experiments.arguments import run_command
from hrljax.experiments.reproduce import main

if __name__ == "__main__":
    sys.exit(run_command(main, sys.argv[1:]))
