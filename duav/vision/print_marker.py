"""Write a printable marker at true scale: ``python -m duav.vision.print_marker OUT.svg``.

The sticker is printed flat: the plate is ``plate_width_m`` x ``plate_height_m`` measured along
the plate, dots at their plate coordinates (s, v). The fold line (dashed) and the dimensions are
drawn outside the plate; print at 100 % (no "fit to page").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from duav.vision.marker import MarkerModel, MarkerModelError, load_marker


def _hex(bgr: tuple[int, int, int]) -> str:
    b, g, r = bgr
    return f"#{r:02x}{g:02x}{b:02x}"


def marker_svg(m: MarkerModel, margin_mm: float = 20.0) -> str:
    """SVG text (units: mm) of the flat sticker with fold line and dimensions."""
    W, H = m.plate_width_m * 1000, m.plate_height_m * 1000
    tw, th = W + 2 * margin_mm, H + 2 * margin_mm
    ox, oy = margin_mm, margin_mm  # plate top-left
    cx, cy = ox + W / 2, oy + H / 2  # fold line middle = marker origin
    r = m.dot_radius_m * 1000
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{tw:.2f}mm" height="{th:.2f}mm" '
        f'viewBox="0 0 {tw:.2f} {th:.2f}">',
        f'<title>{m.name}: {W:.0f} x {H:.0f} mm, fold {m.fold_inside_angle_deg:g} deg inside, '
        f'dots {2 * r:.0f} mm</title>',
        f'<rect x="{ox:.3f}" y="{oy:.3f}" width="{W:.3f}" height="{H:.3f}" '
        f'fill="{_hex(m.plate_bgr)}"/>',
    ]
    for name, (s, v) in zip(m.names, m.plate_sv_m, strict=True):
        x, y = cx + s * 1000, cy - v * 1000  # v up on the sticker
        out.append(f'<circle cx="{x:.3f}" cy="{y:.3f}" r="{r:.3f}" fill="{_hex(m.dot_bgr)}"/>')
        out.append(f'<text x="{x:.3f}" y="{y + 0.9:.3f}" font-size="2.5" text-anchor="middle" '
                   f'fill="#7a5c00">{name}</text>')
    out += [
        f'<line x1="{cx:.3f}" y1="{oy - 8:.3f}" x2="{cx:.3f}" y2="{oy + H + 8:.3f}" '
        'stroke="black" stroke-width="0.3" stroke-dasharray="2,1.5"/>',
        f'<text x="{cx + 1:.3f}" y="{oy - 9:.3f}" font-size="3">fold (valley seen from the back: '
        f'{m.fold_inside_angle_deg:g} deg inside angle, printed face convex)</text>',
        f'<line x1="{ox:.3f}" y1="{oy + H + 6:.3f}" x2="{ox + W:.3f}" y2="{oy + H + 6:.3f}" '
        'stroke="black" stroke-width="0.25"/>',
        f'<text x="{cx:.3f}" y="{oy + H + 11:.3f}" font-size="3.5" text-anchor="middle">'
        f'{W:.1f} mm</text>',
        f'<line x1="{ox - 6:.3f}" y1="{oy:.3f}" x2="{ox - 6:.3f}" y2="{oy + H:.3f}" '
        'stroke="black" stroke-width="0.25"/>',
        f'<text x="{ox - 8:.3f}" y="{cy:.3f}" font-size="3.5" text-anchor="middle" '
        f'transform="rotate(-90 {ox - 8:.3f} {cy:.3f})">{H:.1f} mm</text>',
        f'<text x="{ox:.3f}" y="{th - 2:.3f}" font-size="2.5">print at 100 %: this bar is '
        f'50 mm</text>',
        f'<line x1="{ox + 45:.3f}" y1="{th - 3:.3f}" x2="{ox + 95:.3f}" y2="{th - 3:.3f}" '
        'stroke="black" stroke-width="0.5"/>',
        "</svg>",
    ]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m duav.vision.print_marker", description=__doc__)
    ap.add_argument("out", type=Path, help="output .svg")
    ap.add_argument("--marker", type=Path, default=None, help="marker YAML (default: packaged)")
    args = ap.parse_args(argv)
    try:
        m = load_marker(args.marker)
    except MarkerModelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.write_text(marker_svg(m))
    print(f"written {args.out} ({m.plate_width_m * 1000:.0f} x {m.plate_height_m * 1000:.0f} mm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
