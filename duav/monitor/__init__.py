"""``python -m duav.monitor``: watch a running graph from a laptop (see duav.runtime.monitor).

Only :mod:`duav.runtime` imports Zenoh, so this package is a thin entry point.
"""

from duav.runtime.monitor import main

__all__ = ["main"]
