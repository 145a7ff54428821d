#!/usr/bin/env python
"""Run a pendulum swing-up agent (gymnax Pendulum-v1: hybrid selector or flat PGPE); see ``--help``."""
import sys

from hrljax.experiments.arguments import run_command
from hrljax.experiments.pendulum_cli import main

if __name__ == "__main__":
    sys.exit(run_command(main, sys.argv[1:]))
