"""Run reports from MCAP recordings: ``python -m duav.report RUN.mcap [--out DIR]``.

* :mod:`duav.report.analysis` -- the numbers (pure numpy functions, tested on synthetic data);
* :mod:`duav.report.load` -- one pass over a recording into arrays per message type;
* :mod:`duav.report.plots`, :mod:`duav.report.html` -- PNGs (matplotlib Agg) and the page;
* :mod:`duav.report.build` -- :func:`build_report` (one run) and :func:`build_compare`
  (``--compare``: thesis table 4.1 and figures 4.4/4.5 for several runs).
"""

from duav.report.build import Options, build_compare, build_report

__all__ = ["Options", "build_compare", "build_report"]
