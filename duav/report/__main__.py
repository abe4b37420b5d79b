"""``python -m duav.report RUN.mcap [--out DIR]`` or ``--compare A.mcap B.mcap --labels a,b``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from duav.report.build import Options, build_compare, build_report
from duav.runtime.recording import RecordingError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m duav.report",
        description="HTML report (index.html + PNGs + csv/) of a duav MCAP recording, or a "
                    "comparison of several runs (thesis table 4.1, figure 4.4).")
    ap.add_argument("recording", nargs="?", help="the run's MCAP file")
    ap.add_argument("--compare", nargs="+", metavar="MCAP", help="compare these runs")
    ap.add_argument("--labels", default=None,
                    help="comma-separated labels of the --compare runs (default: file names)")
    ap.add_argument("--out", default=None,
                    help="output folder (default: RECORDING minus .mcap + _report, or "
                         "compare_report)")
    ap.add_argument("--axis", choices="xyz", default="y", help="--compare: axis of fig. 4.4")
    ap.add_argument("--rate-hz", type=float, default=100.0,
                    help="resampling rate before differentiation (default 100)")
    ap.add_argument("--smooth-s", type=float, default=0.05,
                    help="moving-average window before each differentiation (default 0.05)")
    ap.add_argument("--no-csv", action="store_true", help="skip the per-key CSV export")
    ap.add_argument("--foxglove", action="store_true",
                    help="instead of the HTML report, write a Foxglove-readable MCAP (the live "
                         "view's channels; --out names it, default RECORDING.foxglove.mcap)")
    args = ap.parse_args(argv)
    if bool(args.recording) == bool(args.compare):
        ap.error("give one RECORDING, or --compare A.mcap B.mcap ...")
    if args.rate_hz <= 0 or args.smooth_s < 0:
        ap.error("--rate-hz must be > 0 and --smooth-s >= 0")
    if args.foxglove:
        if args.compare or not args.recording:
            ap.error("--foxglove converts one RECORDING")
        return _foxglove(args.recording, args.out)
    opts = Options(rate_hz=args.rate_hz, smooth_s=args.smooth_s, csv=not args.no_csv)
    try:
        if args.compare:
            labels = (args.labels.split(",") if args.labels
                      else [Path(p).stem for p in args.compare])
            if len(labels) != len(args.compare):
                ap.error(f"{len(args.compare)} recordings but {len(labels)} labels")
            index = build_compare(args.compare, labels, args.out or "compare_report", opts,
                                  "xyz".index(args.axis))
        else:
            out = args.out or str(Path(args.recording).with_suffix("")) + "_report"
            index = build_report(args.recording, out, opts)
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(index)
    return 0


def _foxglove(recording: str, out: str | None) -> int:
    from duav.view.export import export_foxglove

    try:
        st = export_foxglove(recording, out)
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    note = " (the recording is truncated: converted up to the damage)" if st.truncated else ""
    print(f"{st.path}: {sum(st.written.values())} Foxglove messages from {st.read} recorded"
          f"{note}", file=sys.stderr)
    print(st.path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
