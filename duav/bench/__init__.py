"""Benchmarks: ``python -m duav.bench NAME [options]``.

Every benchmark is a module ``duav.bench.<name>`` exposing

* ``add_arguments(parser: argparse.ArgumentParser) -> None`` -- its own options
  (every benchmark also gets ``--smoke`` for a seconds-long CI run and ``--out``);
* ``run(args: argparse.Namespace) -> dict`` -- measures *our figure beside its
  baseline in the same run* and returns a JSON-serialisable result with a
  ``"rows"`` list of flat dicts (printed as the table) and any detail besides.

:func:`duav.bench.common.main` prints the table and writes
``bench-results/<name>-<UTC time>.json`` (plus machine facts) so figures in
``docs/benchmarks.md`` can be traced to a run.
"""

BENCHMARKS = ("transport", "vision", "fusion", "fri", "camera", "docking", "occlusion", "krc",
              "resilience", "foxglove", "recording", "soak", "recorder_write")
