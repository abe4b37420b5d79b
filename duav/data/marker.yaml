# The thesis marker (section 2.5.2): a magenta sticker folded over a bent plate.
# Single source of truth read by the renderer (duav.sim.camera) and the detector
# (duav.vision.detector) through duav.vision.marker.load_marker().
#
# Marker frame m: origin at the middle of the fold line, x across the fold, y along it,
# z toward the camera (out of the printed face). Each half falls back from the fold by
# (180 - fold_inside_angle_deg) / 2 = 12.5 deg. A dot at plate coordinates (s, v) -- s the
# distance from the fold measured ALONG the plate (signed, +x half positive), v along the
# fold -- sits at (s cos a, v, -|s| sin a) with a = 12.5 deg.
# Layout: reference/marker-layout.md (measured ordering rule: hull corners A-D, inner E-H).
name: duav-thesis-marker
plate_width_m: 0.12        # across the fold (flat, along the plate), centred on the fold
plate_height_m: 0.08       # along the fold
fold_inside_angle_deg: 155.0
dot_diameter_m: 0.012
colors_bgr:                # printed colours under neutral light (renderer; print_marker)
  plate: [190, 40, 230]    # magenta, OpenCV hue ~156 of 180
  dot: [30, 220, 240]      # yellow, OpenCV hue ~27
dots:                      # model order = the order of image_points in every result
  - {name: A, s_m: 0.049, v_m: 0.029}
  - {name: B, s_m: -0.049, v_m: 0.029}
  - {name: C, s_m: -0.049, v_m: -0.029}
  - {name: D, s_m: 0.049, v_m: -0.029}
  - {name: E, s_m: 0.013, v_m: 0.012}
  - {name: F, s_m: 0.034, v_m: 0.002}
  - {name: G, s_m: -0.014, v_m: 0.013}
  - {name: H, s_m: -0.031, v_m: -0.003}
hull_dots: [A, B, C, D]    # the convex-hull corners, in this winding (front view)
