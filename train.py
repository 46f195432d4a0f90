#!/usr/bin/env python
"""Train a Stable-Baselines3 policy on a tether env and compare it with the baselines (``--help``).

The harness is the package :mod:`agents.harness`; this file is its command line, as is ``tether-train``.
"""

import sys

from agents.harness.cli import main

if __name__ == "__main__":
    sys.exit(main())
