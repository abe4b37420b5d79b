"""Issue 14 item 4 (speed) changes nothing the detector reports.

The faster mechanisms against the ones they replaced, on seeded bench-style frames (every
webcam condition of the vision bench, marker-free clutter, tracked sequences with a grazed
dot):

* a region's rings and sub-pixel centres measured only for the blobs still in the running
  (and late for the large "other" blobs) against every blob measured
  (``MarkerPipeline._measure_all``), a large crop's blobs measured each in its own window
  (their windows stacked in one strip image, or one by one: ``_strip_layout``) against
  crop-wide images and integral images (``_WINDOW_COST_PX``, ``_RingPrep``): the same
  ok/refused decision, reason, dot count, search region, pose, covariance and per-dot info
  on every frame, and the same outcome (dot sets, other blobs, pool) of every region;
* :func:`duav.vision.detector._dot_groups` (whole-array selection of the distinct groups)
  against the per-seed loop it replaced, on seeded random dot sets: the same groups in the
  same order.
"""

import math

import numpy as np
import pytest

from duav.bench.vision import _blur_end, _graze_one_dot, _pose, webcam_condition_list
from duav.geometry import exp_se3
from duav.sim.camera import RenderConfig, Renderer
from duav.vision import detector
from duav.vision.detector import MarkerPipeline, VisionConfig


def _frames(cam, marker) -> list[list[np.ndarray]]:
    """Sequences of frames: single frames of each (f) condition and of marker-free clutter
    (sequences of one), and two tracked sequences (the last frame of one with a grazed dot)."""
    seqs: list[list[np.ndarray]] = []
    for k, (_name, rcfg, (lo, hi), extra) in enumerate(webcam_condition_list()):
        rng = np.random.default_rng([77, k])
        r = Renderer(rcfg, cam, marker)
        for _ in range(2):
            T = _pose(rng, lo, hi, 45.0)
            T1 = _blur_end(T, extra["blur"], cam.fx, rng) if "blur" in extra else None
            occ = [_graze_one_dot(r, T, rng)] if extra.get("graze") else []
            seqs.append([r.render(T, T1, occluders=occ).copy()])
    rc = Renderer(RenderConfig(scene="distractors", seed=77, n_distractors=80), cam, marker)
    seqs += [[rc.render(None).copy()] for _ in range(3)]
    for seed in (41, 42):
        r = Renderer(RenderConfig(scene="distractors" if seed == 42 else "office", seed=seed,
                                  plate_clutter=4 if seed == 42 else 0), cam, marker)
        rng = np.random.default_rng(seed)
        T = _pose(rng, 0.35, 1.0, 35.0)
        step = exp_se3(np.concatenate([rng.uniform(-1, 1, 3) * math.radians(40.0) / 30.0,
                                       rng.uniform(-1, 1, 3) * 0.3 / 30.0 / math.sqrt(3)]))
        seq = []
        for j in range(6):
            occ = [_graze_one_dot(r, T, rng)] if seed == 41 and j == 5 else []
            seq.append(r.render(T, occluders=occ).copy())
            T = T @ step
        seqs.append(seq)
    return seqs


def _run(det: MarkerPipeline, seqs: list[list[np.ndarray]]) -> tuple[list, list]:
    """The results of every frame and the outcome of every magenta region examined."""
    regions = []
    region = det._region

    def recording(*args):
        regions.append(region(*args))
        return regions[-1]

    det._region = recording  # the instance's own attribute: the method it wraps unchanged
    out = []
    for seq in seqs:
        det.reset_tracking()
        out += [det.process(img) for img in seq]
    return out, regions


def _same_arrays(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)


def _same_regions(got: list, expected: list) -> None:
    """Region by region: the same dot count, candidate sets, other blobs, dot info, pool."""
    assert len(got) == len(expected)
    n_others = 0
    for a, b in zip(got, expected, strict=True):
        assert (a.reason, a.n_dots) == (b.reason, b.n_dots)
        for f in ("centres_px", "dot_info"):
            _same_arrays(getattr(a, f), getattr(b, f))
        # the other blobs (measured when first used): made here
        _same_arrays([o() for o in a.others_px], [o() for o in b.others_px])
        n_others += sum(len(o()) for o in a.others_px)
        assert (a.pool is None) == (b.pool is None)
        if a.pool is not None:
            _same_arrays([a.pool[0], a.pool[1], a.pool[3]()],
                         [b.pool[0], b.pool[1], b.pool[3]()])
            _same_arrays(a.pool[2], b.pool[2])
    assert n_others > 0  # the other blobs' sub-pixel centres are compared, not only dots


@pytest.mark.parametrize("strip", [True, False])
def test_faster_measurement_reports_what_the_full_one_did(cam, marker, monkeypatch, strip):
    """``strip``: a windowed crop's blob windows stacked in one image (borders: a strip,
    ring sums: shelves; the default), else measured window by window."""
    seqs = _frames(cam, marker)
    ref = MarkerPipeline(VisionConfig(), cam, marker)
    ref._measure_all = True
    with monkeypatch.context() as mp:
        # crop-wide images, integral images past 12 blobs: the measurement before the change
        mp.setattr(detector, "_WINDOW_COST_PX", 10 ** 12)
        expected, reg_expected = _run(ref, seqs)
    strips, shelves = [], []
    strip_layout, shelf_layout = detector._strip_layout, detector._shelf_layout

    def counted_strip(boxes, gap):
        out = strip_layout(boxes, gap)
        strips.append(out is not None)
        return out

    def counted_shelf(boxes):
        shelves.append(len(boxes))
        return shelf_layout(boxes)

    monkeypatch.setattr(detector, "_strip_layout", counted_strip)
    monkeypatch.setattr(detector, "_shelf_layout", counted_shelf)
    if not strip:
        monkeypatch.setattr(detector, "_STRIP_WASTE", 0.0)
    got, reg_got = _run(MarkerPipeline(VisionConfig(), cam, marker), seqs)
    # the windowed path ran, the chosen way
    assert len(strips) > 0 and any(strips) == strip and bool(shelves) == strip
    _same_regions(reg_got, reg_expected)
    assert len(got) == len(expected) == sum(map(len, seqs))
    n_ok = 0
    for a, b in zip(got, expected, strict=True):
        assert (a.ok, a.reason, a.n_dots, a.roi) == (b.ok, b.reason, b.n_dots, b.roi)
        assert (a.c_T_m is None) == (b.c_T_m is None)
        if a.c_T_m is None:
            continue
        n_ok += a.ok
        np.testing.assert_allclose(a.c_T_m, b.c_T_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.image_points, b.image_points, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-9, atol=0)
        np.testing.assert_allclose(a.extra["dot_info"], b.extra["dot_info"], rtol=0, atol=1e-9)
    # the frames exercise both outcomes and the marker-free path (no pose at all)
    assert 10 <= n_ok < len(got)
    assert sum(r.c_T_m is None for r in got) >= 3


def _grow_groups_every_seed(c, r, ring_bgr, n, chroma_tol):
    """The growth before the (n-1)-core cut: from every dot, all seeds at once."""
    k = len(c)
    chrom = ring_bgr / np.maximum(ring_bgr.sum(axis=1, keepdims=True), 1.0)
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    rmax = np.maximum(r[:, None], r[None])
    alike = ((rmax < 1.6 * np.minimum(r[:, None], r[None]))
             & (np.linalg.norm(chrom[:, None] - chrom[None], axis=2) < chroma_tol)
             & (d < 24.0 * rmax))
    ar = np.arange(k)
    chosen = np.empty((2, k, n), np.int64)
    valid = np.ones((2, k), bool)
    for m, grow in enumerate(("seed", "group")):
        free = alike.copy()
        free[ar, ar] = False
        cost = d.copy()
        chosen[m, :, 0] = ar
        for step in range(1, n):
            valid[m] &= free.any(axis=1)
            j = np.argmin(np.where(free, cost, np.inf), axis=1)
            chosen[m, :, step] = j
            free &= alike[j]
            free[ar, j] = False
            if grow == "group":
                cost += d[j]
    return d, chosen, valid


@pytest.mark.parametrize("seed", [6, 7])
def test_growth_from_the_core_is_the_growth_from_every_seed(seed):
    """Growing groups only from the alike graph's (n-1)-core seeds (a clutter region's other
    seeds cannot grow n mutually alike members) finds the same valid groups, member by member,
    and the same distances, as growing from every seed; shared pair tables change nothing."""
    rng = np.random.default_rng(seed)
    n_valid = n_cut = 0
    for trial in range(80):
        k = int(rng.integers(9, 100))
        c = rng.uniform(0, rng.uniform(60, 1200), (k, 2))
        r = rng.uniform(2, rng.uniform(2.5, 12), k)
        ring = rng.uniform(50, 255, (k, 3)) if trial % 3 else np.ones((k, 3))
        tables = detector._pair_tables(c, r, ring)
        for tol in (0.025, 0.035, math.inf):
            d0, ch0, v0 = _grow_groups_every_seed(c, r, ring, 8, tol)
            for t in (None, tables):
                d1, ch1, v1 = detector._grow_groups(c, r, ring, 8, tol, t)
                np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-12)
                np.testing.assert_array_equal(v1, v0)
                np.testing.assert_array_equal(ch1[v1], ch0[v0])
            n_valid += int(v0.sum())
            alike = tables.near & (tables.chroma < tol)
            n_cut += int(k - detector._clique_core(alike, 8).sum())
    assert n_valid > 100 and n_cut > 100  # groups form, and the core cut drops seeds


def _dot_groups_loop(c, r, ring_bgr, n, max_groups, chroma_tol):
    """The per-seed loop _dot_groups used to pick the distinct groups (the growth shared)."""
    k = len(c)
    d, chosen, valid = detector._grow_groups(c, r, ring_bgr, n, chroma_tol)
    seen, groups = set(), []
    for i in range(k):
        for m in range(2):
            if not valid[m, i]:
                continue
            key = tuple(sorted(chosen[m, i].tolist()))
            if key in seen:
                continue
            seen.add(key)
            g = np.array(key)
            groups.append((float(d[np.ix_(g, g)].sum() / np.mean(r[g])), g))
    groups.sort(key=lambda t: t[0])
    return [g for _, g in groups[:max_groups]]


@pytest.mark.parametrize("seed", [3, 4])
def test_dot_groups_are_the_loops_groups_in_its_order(seed):
    rng = np.random.default_rng(seed)
    n_groups = 0
    for trial in range(60):
        k = int(rng.integers(9, 100))
        c = rng.uniform(0, rng.uniform(60, 1200), (k, 2))
        r = rng.uniform(2, rng.uniform(2.5, 12), k)
        ring = rng.uniform(50, 255, (k, 3)) if trial % 3 else np.ones((k, 3))
        for tol in (0.025, 0.035, math.inf):
            want = _dot_groups_loop(c, r, ring, 8, 12, tol)
            got = detector._dot_groups(c, r, ring, 8, 12, tol)
            assert len(got) == len(want)
            for g, w in zip(got, want, strict=True):
                np.testing.assert_array_equal(g, w)
            n_groups += len(got)
    assert n_groups > 100  # the draws form groups, not only empty lists


def test_component_at_is_the_labelled_component(seed=5):
    """The tracked path's flood fill of the plate's magenta component against labelling."""
    import cv2

    rng = np.random.default_rng(seed)
    n_hit = 0
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(20, 200, 2))
        mask = np.where(rng.random((h, w)) < rng.uniform(0.5, 0.85), 255, 0).astype(np.uint8)
        mask = detector._open(mask, 2)
        _, lab = cv2.connectedComponents(mask, connectivity=8)
        for _ in range(5):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            comp = detector._component_at(mask, x, y)
            if lab[y, x] == 0:
                assert comp is None
                continue
            n_hit += 1
            np.testing.assert_array_equal(comp, np.where(lab == lab[y, x], 255, 0))
    assert n_hit > 60  # most draws land on a component


def _regions_with_stats(mask, min_area, max_regions):
    """The large-crop region listing before: one labelling with stats, largest first."""
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
        mask, 8, cv2.CV_32S, cv2.CCL_BBDT)
    if n < 2:
        return []
    area = stats[:, cv2.CC_STAT_AREA].copy()
    area[0] = 0
    out = []
    for lab in np.argsort(-area, kind="stable")[:max_regions]:
        if area[lab] < min_area or area[lab] == 0:
            break
        x, y, w, h = (int(v) for v in stats[lab, :4])
        out.append((cv2.compare(labels[y:y + h, x:x + w], int(lab), cv2.CMP_EQ), (x, y, w, h),
                    int(area[lab])))
    return out


@pytest.mark.parametrize("seed", [8, 9])
def test_large_crop_regions_are_the_labelled_ones(seed):
    """Large crops' regions (boxes from outer borders, counts inside the box) against one
    labelling with stats: the same masks, boxes and areas in the same order -- with
    components inside other components' holes, equal areas and more regions than kept."""
    import cv2

    rng = np.random.default_rng(seed)
    n_regions = n_nested = 0
    for trial in range(12):
        h, w = int(rng.integers(450, 700)), int(rng.integers(450, 900))  # > 200 000 px
        mask = np.zeros((h, w), np.uint8)
        for _ in range(int(rng.integers(5, 60))):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            r = int(rng.integers(3, 60))
            if rng.random() < 0.3:  # a ring with a blob inside its hole
                cv2.circle(mask, (x, y), r + 12, 255, 5)
                cv2.circle(mask, (x, y), max(r // 3, 2), 255, -1)
                n_nested += 1
            elif rng.random() < 0.5:
                cv2.rectangle(mask, (x, y), (x + r, y + int(rng.integers(3, 40))), 255, -1)
            else:
                cv2.circle(mask, (x, y), r, 255, -1)
        if trial % 4 == 0:  # equal areas: ties keep the labels' order
            cv2.rectangle(mask, (5, 5), (24, 24), 255, -1)
            cv2.rectangle(mask, (w - 25, h - 25), (w - 6, h - 6), 255, -1)
        noise = rng.random((h, w)) < 0.002
        mask[noise] = 255
        for min_area, max_regions in ((300, 24), (1, 200), (50, 5)):
            want = _regions_with_stats(mask, min_area, max_regions)
            got = list(detector._regions(mask, min_area, max_regions))
            assert [g[1:] for g in got] == [x[1:] for x in want]
            for g, x in zip(got, want, strict=True):
                np.testing.assert_array_equal(g[0], x[0])
            n_regions += len(got)
    assert n_regions > 200 and n_nested > 10
