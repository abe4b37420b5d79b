# The README's "Measured" table: each row names its record under docs/results/, the values it
# reads (dotted paths) and how they are printed. Rebuild: python -m duav.bench.headline
# (tests/unit/test_headline.py fails when README.md differs from these records).
- what: Foxglove live view, one viewer (3 rounds, interleaved with no view and an idle view)
  record: foxglove-20261216T034419Z.json
  values: {cpu: rows.2.view_cpu_pct, lo: rows.2.view_cpu_pct_range.0, hi: rows.2.view_cpu_pct_range.1,
           miss: rows.2.krc_missed, m_lo: rows.2.krc_missed_range.0, m_hi: rows.2.krc_missed_range.1,
           miss0: rows.0.krc_missed, m0_lo: rows.0.krc_missed_range.0, m0_hi: rows.0.krc_missed_range.1,
           load: machine.loadavg.0}
  figure: "{cpu:.2f} % of a core [{lo:.2f}–{hi:.2f}] (goal ≤ 5 %); FRI misses per window {miss:.0f} [{m_lo:.0f}–{m_hi:.0f}] vs {miss0:.0f} [{m0_lo:.0f}–{m0_hi:.0f}] with no view; load {load:.0f}"
  command: python -m duav.bench foxglove
- what: repeating mission on the real graph (5-minute soak)
  record: soak-20261216T061930Z.json
  values: {caught: total.caught, n: total.attempts, pct: total.catch_%, cyc: total.cycle_s.p50, load: machine.loadavg.0}
  figure: "{caught}/{n} attempts caught against truth ({pct:.0f} %, goal ≥ 95 % — not met), 0 false grabs, cycle p50 {cyc:.1f} s; load {load:.0f} (a 30-minute soak on a quiet machine is still to run)"
  command: python -m duav.bench soak --minutes 5 --window-min 1 --floor-s 10
