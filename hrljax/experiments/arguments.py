"""Command-line arguments the project's way: a bad one exits with status 2 and one line on stderr."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose errors are one line ``PROG: error: MESSAGE`` on stderr and
    exit status 2, without the usage dump."""

    def error(self, message):
        usage_error(self.prog, message)


def usage_error(prog: str, message: str):
    """Write ``PROG: error: MESSAGE`` to stderr and exit with status 2."""
    sys.stderr.write(f"{prog}: error: {message}\n")
    raise SystemExit(2)
