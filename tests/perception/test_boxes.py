"""Box geometry: IoU against brute force, NMS against a reference, coding round trip."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.perception import boxes as bx


def _random_boxes(rng, n):
    return np.column_stack(
        [
            rng.uniform(-3, 3, n),
            rng.uniform(-3, 3, n),
            rng.uniform(0.5, 1, n),
            rng.uniform(1, 5, n),
            rng.uniform(0.8, 2.5, n),
            rng.uniform(1, 2, n),
            rng.uniform(-np.pi, np.pi, n),
        ]
    )


def _raster_iou(a, b, res=0.02):
    """Brute-force BEV IoU on a fine grid (reference)."""
    xs = np.arange(-8, 8, res) + res / 2
    X, Y = np.meshgrid(xs, xs)

    def inside(box):
        c, s = np.cos(box[6]), np.sin(box[6])
        dx, dy = X - box[0], Y - box[1]
        return (np.abs(c * dx + s * dy) <= box[3] / 2) & (np.abs(-s * dx + c * dy) <= box[4] / 2)

    ia, ib = inside(a), inside(b)
    return (ia & ib).sum() / max(1, (ia | ib).sum())


def test_bev_iou_matches_rasterised_brute_force():
    """Rotated BEV IoU agrees with a 2 cm raster to within 0.01."""
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 12), _random_boxes(rng, 12)
    iou = bx.bev_iou(a, b)
    for i in range(12):
        assert iou[i, i] == pytest.approx(_raster_iou(a[i], b[i]), abs=0.01)


def test_iou_identity_symmetry_and_axis_aligned_closed_form():
    """IoU(a, a) = 1, IoU symmetric; two 4x2 boxes offset 1 m along x: 6/10; 3D halves with half height overlap."""
    rng = np.random.default_rng(1)
    a = _random_boxes(rng, 6)
    assert np.allclose(np.diag(bx.bev_iou(a, a)), 1.0)
    assert np.allclose(bx.bev_iou(a, a), bx.bev_iou(a, a).T)
    p = np.array([[0.0, 0, 1, 4, 2, 2, 0]])
    q = np.array([[1.0, 0, 1, 4, 2, 2, 0]])
    assert bx.bev_iou(p, q)[0, 0] == pytest.approx(6 / 10)  # overlap 3x2, union 8+8-6
    r = np.array([[0.0, 0, 2, 4, 2, 2, 0]])  # z shifted by half the height
    assert bx.iou_3d(p, r)[0, 0] == pytest.approx(8 / 24)  # overlap 4*2*1 = 8, union 16+16-8


def _reference_nms(boxes, scores, thr):
    keep = []
    for i in np.argsort(-scores, kind="stable"):
        if all(_raster_iou(boxes[i], boxes[j], 0.04) <= thr for j in keep):
            keep.append(i)
    return keep


def test_nms_matches_brute_force_reference():
    """Greedy NMS keeps the same boxes as a reference using rasterised IoU (clusters well separated from the threshold)."""
    rng = np.random.default_rng(2)
    centres = np.array([[0, 0], [5, 0], [0, 5]])
    boxes = []
    for c in centres:
        for k in range(4):
            boxes.append([c[0] + 0.2 * k, c[1], 1, 4, 2, 1.5, 0.05 * k])
    boxes = np.array(boxes, float)
    scores = rng.permutation(len(boxes)).astype(float)
    keep = bx.nms_bev(boxes, scores, 0.5)
    assert sorted(keep.tolist()) == sorted(_reference_nms(boxes, scores, 0.5))
    assert len(keep) == 3


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-30, 30),
    st.floats(-10, 10),
    st.floats(-1, 2),
    st.floats(2, 8),
    st.floats(1, 3),
    st.floats(1, 3),
    st.floats(-3, 3),
)
def test_box_coding_round_trip(x, y, z, length, w, h, yaw):
    """decode(encode(g, a), a) = g for any box and the detector's anchor."""
    a = np.array([[10.0, 0.0, 0.775, 4.8, 1.95, 1.55, 0.0]])
    g = np.array([[x, y, z, length, w, h, yaw]])
    assert np.allclose(bx.decode_boxes(bx.encode_boxes(g, a), a), g, atol=1e-9)


def test_direction_bin_resolves_pi_ambiguity():
    """A yaw regressed modulo π plus its direction bin recovers the true yaw."""
    yaw = np.linspace(-np.pi + 0.01, np.pi - 0.01, 50)
    label = bx.direction_label(yaw, np.pi / 4)
    ambiguous = yaw + np.pi * (np.arange(50) % 2)
    rec = bx.wrap_angle(bx.apply_direction(ambiguous, label, np.pi / 4))
    assert np.allclose(np.abs(bx.wrap_angle(rec - yaw)), 0.0, atol=1e-9)


def _corners(boxes):
    from cavshield.perception.sensors import box_corners_bev

    return box_corners_bev(boxes)


def test_clipped_intersection_equals_the_reference_and_the_raster():
    """Green's-theorem clipping gives the reference vertex-set area (to 1e-9 m²) and the 2 cm raster's IoU."""
    rng = np.random.default_rng(3)
    a, b = _random_boxes(rng, 400), _random_boxes(rng, 400)
    ca, cb = _corners(a), _corners(b)
    fast = bx.polygon_intersection_area_clipped(ca, cb)
    assert np.allclose(fast, bx.polygon_intersection_area(ca, cb), atol=1e-9)
    area = a[:, 3] * a[:, 4] + b[:, 3] * b[:, 4]
    for i in range(12):
        assert fast[i] / (area[i] - fast[i]) == pytest.approx(_raster_iou(a[i], b[i]), abs=0.01)


@pytest.mark.parametrize(
    "a, b, expected",
    [
        # identical rotated boxes: the whole 4 x 2 area (every edge shared, same direction)
        ([0.3, -0.2, 0, 4, 2, 1, 0.7], [0.3, -0.2, 0, 4, 2, 1, 0.7], 8.0),
        # axis-aligned, offset 1 m along x: shared top and bottom edge lines, overlap 3 x 2
        ([0, 0, 0, 4, 2, 1, 0], [1, 0, 0, 4, 2, 1, 0], 6.0),
        # touching along a whole edge from opposite sides: zero area
        ([0, 0, 0, 4, 2, 1, 0], [0, 2, 0, 4, 2, 1, 0], 0.0),
        # touching at a corner only
        ([0, 0, 0, 4, 2, 1, 0], [4, 2, 0, 4, 2, 1, 0], 0.0),
        # b inside a (no edge crossings): area of b
        ([0, 0, 0, 6, 4, 1, 0.2], [0.1, 0.1, 0, 2, 1, 1, 1.0], 2.0),
        # disjoint
        ([0, 0, 0, 4, 2, 1, 0.3], [10, 0, 0, 4, 2, 1, -0.3], 0.0),
        # a cross: two 4 x 2 boxes at right angles about one centre overlap in a 2 x 2 square
        ([0, 0, 0, 4, 2, 1, 0], [0, 0, 0, 4, 2, 1, np.pi / 2], 4.0),
    ],
)
def test_clipped_intersection_degenerate_cases(a, b, expected):
    """Shared, touching and nested boundaries: the closed-form areas, both argument orders."""
    ca, cb = _corners(np.array([a], float)), _corners(np.array([b], float))
    assert bx.polygon_intersection_area_clipped(ca, cb)[0] == pytest.approx(expected, abs=1e-9)
    assert bx.polygon_intersection_area_clipped(cb, ca)[0] == pytest.approx(expected, abs=1e-9)
    assert bx.polygon_intersection_area(ca, cb)[0] == pytest.approx(expected, abs=1e-9)


def _clustered_boxes(rng, n_objects, per_object, spread):
    centres = np.column_stack([rng.uniform(0, 40, n_objects), rng.uniform(-10, 10, n_objects)])
    base = np.column_stack(
        [
            centres,
            np.full(n_objects, 0.8),
            rng.uniform(3.5, 5.5, n_objects),
            rng.uniform(1.6, 2.2, n_objects),
            np.full(n_objects, 1.5),
            rng.uniform(-0.3, 0.3, n_objects) + np.pi * (rng.random(n_objects) < 0.2),
        ]
    )
    boxes = np.repeat(base, per_object, axis=0)
    boxes[:, :2] += rng.normal(0, spread, (len(boxes), 2))
    boxes[:, 3:5] *= 1 + rng.normal(0, 0.05, (len(boxes), 2))
    boxes[:, 6] += rng.normal(0, 0.1, len(boxes))
    return boxes


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("threshold", [0.0, 0.1, 0.3, 0.5, 0.7, 1.0])
def test_fast_nms_keeps_the_reference_indices(seed, threshold):
    """Round-based NMS with the bounding-rectangle pre-filter keeps exactly the reference's indices, in order."""
    rng = np.random.default_rng(seed)
    boxes = _clustered_boxes(rng, int(rng.integers(1, 12)), int(rng.integers(1, 15)), float(rng.uniform(0.05, 1.5)))
    scores = rng.random(len(boxes))
    if seed % 4 == 0:
        scores = np.round(scores, 1)  # ties: the stable order decides
    assert np.array_equal(bx.nms_bev(boxes, scores, threshold), bx.nms_bev_reference(boxes, scores, threshold))


def test_fast_nms_edge_cases():
    """No boxes → none kept; one box → kept; exact duplicates → the first of equal scores kept; bad threshold raises."""
    assert len(bx.nms_bev(np.zeros((0, 7)), np.zeros(0), 0.5)) == 0
    one = np.array([[1.0, 2, 0.8, 4, 2, 1.5, 0.3]])
    assert bx.nms_bev(one, np.ones(1), 0.5).tolist() == [0]
    assert bx.nms_bev(np.repeat(one, 3, axis=0), np.ones(3), 0.5).tolist() == [0]
    for nms in (bx.nms_bev, bx.nms_bev_reference):
        with pytest.raises(ValueError, match="iou_threshold"):
            nms(one, np.ones(1), 1.5)


def test_iou_lower_bound_never_exceeds_the_iou():
    """The inscribed-rectangle bound lies in [0, IoU] for random and near-duplicate pairs, and is tight (= IoU)
    for a box with itself and for equal-yaw, equal-size boxes shifted along their axis."""
    rng = np.random.default_rng(4)
    a = _random_boxes(rng, 2000)
    b = _random_boxes(rng, 2000)
    near = a.copy()
    near[:, :2] += rng.normal(0, 0.3, (2000, 2))
    near[:, 6] += rng.normal(0, 0.1, 2000) + np.pi * (rng.random(2000) < 0.5)  # yaw modulo π

    def pair_iou(p, q):
        inter = bx.polygon_intersection_area(_corners(p), _corners(q))
        return inter / (p[:, 3] * p[:, 4] + q[:, 3] * q[:, 4] - inter)

    for other in (b, near):
        lb = bx.bev_iou_lower_bound(a, other)
        assert np.all(lb >= 0) and np.all(lb <= pair_iou(a, other) + 1e-12)
    assert np.mean(bx.bev_iou_lower_bound(a, near) > 0.3) > 0.3  # not vacuous on near-duplicates
    assert np.allclose(bx.bev_iou_lower_bound(a, a), 1.0)
    shifted = a.copy()
    shifted[:, 0] += 0.5 * np.cos(a[:, 6])
    shifted[:, 1] += 0.5 * np.sin(a[:, 6])
    assert np.allclose(bx.bev_iou_lower_bound(a, shifted), pair_iou(a, shifted))
