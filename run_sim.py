#!/usr/bin/env python3
"""Run an sss config: ``python run_sim.py CONFIG [options]`` (see ``--help``)."""

import sys

if __name__ == "__main__":
    try:
        from sss.cli import main

        rc = main()
    except KeyboardInterrupt:  # Ctrl-C while it loads, or before main() handles it
        print("interrupted", file=sys.stderr)
        rc = 1
    sys.exit(rc)
