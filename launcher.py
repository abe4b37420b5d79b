#!/usr/bin/env python3
"""Start a duav graph: ``python launcher.py graph.yaml [options]`` (see ``--help``)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from duav.runtime.launcher import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
