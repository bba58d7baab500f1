"""What a viewer sees (issue 17): scene warp, colour on the ring, skin detail, blinks, mouth
width, and the start-up of the transfer path.

Only the bundled demo project (tests/transfer_data.py) and synthetic data are used.
"""

import subprocess
import sys

import cv2
import numpy as np
import pytest

import transfer_data as td
from aamcore.transfer import blending
from aamcore.transfer.blending import face_sharpness
from aamcore.transfer.dynamics import blink_closure, signals
from aamcore.transfer.pose import lower_factor


@pytest.fixture(scope="module")
def sparse():
    return td.transfer("sparse")


@pytest.fixture(scope="module")
def unseen():
    return td.unseen()


@pytest.fixture(scope="module")
def scene_clip():
    clip = td.project().training_clips(td.TARGET)[0]
    return td.clip_frames(td.TARGET, clip), td.project().reference_landmarks(td.TARGET, clip)


@pytest.fixture(scope="module")
def rendered(sparse, unseen, scene_clip):
    """(scene-warp results, plain-composite results, scene frames, scene points) every 5th frame."""
    import copy

    plain = copy.copy(sparse)
    plain.blender = None
    frames, pts = scene_clip
    idx = list(range(0, len(unseen[2]), 5))
    new = [sparse.frame(unseen[2][i], frames[i], pts[i]) for i in idx]
    old = [plain.frame(unseen[2][i], frames[i], pts[i]) for i in idx]
    return new, old, frames[idx], pts[idx]


# --------------------------------------------------------------------------- scene warp
def test_delaunay_matches_scipy():
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(1)
    p = rng.uniform(0, 300, (80, 2))
    p[0], p[1] = (-0.0, 5.0), (0.0, 100.0)  # on a vertical line through 0 (-0.0 and 0.0)
    ours = {tuple(sorted(t)) for t in blending.delaunay(p)}
    ref = {tuple(sorted(t)) for t in Delaunay(p).simplices}
    assert ours == ref


def test_delaunay_twins_resolve_to_their_first_point():
    # Closed inner lips put two landmarks on one spot: the later twin is in no triangle,
    # the triangles use the first (as the nearest-point match did before the key lookup).
    rng = np.random.default_rng(2)
    p = rng.uniform(0, 300, (40, 2))
    base = {tuple(sorted(t)) for t in blending.delaunay(p)}
    twins_after = blending.delaunay(np.concatenate([p, p[[5, 17]]]))
    assert {tuple(sorted(t)) for t in twins_after} == base
    twin_first = blending.delaunay(np.concatenate([p[[5]], p]))  # point 0 and point 6 coincide
    assert 6 not in twin_first and 0 in twin_first
    assert {tuple(sorted(5 if v == 0 else v - 1 for v in t)) for t in twin_first} == base


def test_scene_warp_is_identity_for_unmoved_points_and_moves_a_landmark(scene_clip):
    frames, pts = scene_clip
    img, p = frames[0], pts[0]
    same, _ = blending.warp_scene(img, p, p)
    assert np.array_equal(same, img)
    # A bright dot on the chin (point 8) follows the chin when it moves 6 px down.
    dotted = img.copy()
    cx, cy = np.round(p[8]).astype(int)
    cv2.circle(dotted, (int(cx), int(cy)), 2, (255, 0, 255), -1)
    moved = p.copy()
    moved[3:14, 1] += 6
    out, (y0, y1, x0, x1) = blending.warp_scene(dotted, p, moved)
    mag = (out[..., 0].astype(int) > 200) & (out[..., 1] < 60) & (out[..., 2] > 200)
    ys, xs = np.nonzero(mag)
    assert len(ys) > 3
    assert abs(ys.mean() - (cy + 6)) < 1.5 and abs(xs.mean() - cx) < 1.5
    # Outside the warped box the frame is untouched.
    outside = np.ones(img.shape[:2], bool)
    outside[y0:y1, x0:x1] = False
    assert outside.any() and np.array_equal(out[outside], dotted[outside])


def test_scene_warp_does_not_fold_where_the_chin_is_below_the_frame(scene_clip):
    # A close-up whose chin is cut by the frame's bottom edge, and a result whose jaw is
    # higher (the mouth closes): the jaw crosses the edge. Anchors clipped onto the edge
    # lay between the two jaws, and 4 of the triangles outside the face folded (scene and
    # new triangle of opposite orientation: the warp tore the neck and the hair, wild d18
    # onto d3, on 83 of 215 frames).
    frames, pts = scene_clip
    p = pts[0]
    h = int(p[8, 1]) - 6  # the chin 6 px below the bottom edge
    img = frames[0][:h]
    moved = p.copy()
    moved[3:14, 1] -= 12  # the new chin 6 px above it
    clipped = blending.anchor_points(np.concatenate([p, moved]), 0.35, img.shape[:2])
    S, D = np.concatenate([p, clipped]), np.concatenate([moved, clipped])
    assert blending.folds(S, D, blending.delaunay(D)) == 4  # as the warp was
    S, D, tris = blending.scene_mesh(p, moved, shape=img.shape[:2])
    assert (D[68:, 1] > h).any()  # the box goes on below the frame
    assert (tris >= 68).any(1).sum() > 20 and blending.folds(S, D, tris) == 0
    # A face inside the frame keeps the box clipped to it (the exports of such scenes unchanged).
    S, D, _ = blending.scene_mesh(p, p + [0.0, -3.0], shape=frames[0].shape[:2])
    assert np.array_equal(D[68:], blending.anchor_points(np.concatenate([p, p + [0.0, -3.0]]), 0.35,
                                                         frames[0].shape[:2]))
    out, (y0, y1, x0, x1) = blending.warp_scene(img, p, moved)
    assert out.shape == img.shape and y1 == h  # only the frame's own pixels are warped
    assert np.array_equal(out[:y0], img[:y0]) and not np.array_equal(out[y0:y1, x0:x1], img[y0:y1, x0:x1])


# --------------------------------------------------------------------------- pixels
def test_detail_layer_keeps_the_scenes_sharpness(rendered):
    new, old, frames, pts = rendered
    real = np.median([face_sharpness(f, p) for f, p in zip(frames, pts, strict=False)])
    s_new = np.median([face_sharpness(r.image, r.points) for r in new])
    s_old = np.median([face_sharpness(r.image, r.points) for r in old])
    # The model's texture alone is far smoother than the real face (measured ~0.35 with dlib);
    # the detail layer brings it to the real frames' level.
    assert s_old / real < 0.6
    assert s_new / real >= 0.8
    assert s_new / real < 1.6  # not an over-sharpened cartoon either


def test_colour_matches_the_warped_scene_on_the_ring(rendered, sparse):
    new, old, frames, pts = rendered

    def lab(img):
        return cv2.cvtColor(img, cv2.COLOR_RGB2LAB).astype(np.float64)

    d_new, d_old = [], []
    for r, o, f, p in zip(new, old, frames, pts, strict=False):
        base, _ = blending.warp_scene(f, p, r.points, sparse.blender.margin)
        ring = blending.ring_mask(r.mask, max(int(round(2 * sparse.sigma(r.points))), 2))
        d_new.append(np.linalg.norm(lab(r.image)[ring].mean(0) - lab(base)[ring].mean(0)))
        ring_o = blending.ring_mask(o.mask, max(int(round(2 * sparse.sigma(o.points))), 2))
        d_old.append(np.linalg.norm(lab(o.image)[ring_o].mean(0) - lab(f)[ring_o].mean(0)))
    # Mean colour on the ring just inside the mask edge: the fitted gain/offset matches it.
    assert np.median(d_new) < 1.0
    assert np.median(d_new) < 0.5 * np.median(d_old)


def test_colour_transfer_recovers_a_known_gain_and_offset():
    rng = np.random.default_rng(0)
    synth = rng.uniform(50, 200, (40, 40, 3)).astype(np.float32)
    ref = synth * np.array([1.1, 0.9, 1.0], np.float32) + np.array([5, -8, 3], np.float32)
    ring = np.zeros((40, 40), bool)
    ring[5:10] = True
    gain, offset = blending.colour_transfer(synth, ref, ring)
    assert np.allclose(gain, [1.1, 0.9, 1.0], atol=1e-4)
    assert np.allclose(offset, [5, -8, 3], atol=1e-2)


# --------------------------------------------------------------------------- shapes
def _result_shapes(transfer, unseen, scene_pts, lower_scale=None):
    old = transfer.lower_scale
    if lower_scale is not None:
        transfer.lower_scale = lower_scale
    try:
        out = []
        for i, prm in enumerate(unseen[2]):
            f = lower_factor(prm, transfer.source_ratio, transfer.factor_range)
            sim = transfer.scene_similarity(scene_pts[min(i, len(scene_pts) - 1)])
            out.append(transfer.shape(prm.u, prm.l, f, sim))
        return np.array(out)
    finally:
        transfer.lower_scale = old


def test_blink_arrives_in_the_result(sparse, unseen, scene_clip):
    src = signals(unseen[1])["eye"]
    res = signals(_result_shapes(sparse, unseen, scene_clip[1]))["eye"]
    assert blink_closure(src) > 0.4  # bbaf2n has a blink
    assert blink_closure(res) / blink_closure(src) >= 0.7


def test_vertical_lower_factor_keeps_width_and_chin(sparse, unseen, scene_clip):
    src = signals(unseen[1], extra=True)
    iso = signals(_result_shapes(sparse, unseen, scene_clip[1], "isotropic"), extra=True)
    ver = signals(_result_shapes(sparse, unseen, scene_clip[1], "vertical"), extra=True)

    def r(a, b):
        return np.corrcoef(a, b)[0, 1]

    # Scaling the whole lower face makes the mouth widen whenever the jaw drops.
    assert r(ver["width"], src["width"]) > r(iso["width"], src["width"]) + 0.05
    assert r(ver["chin"], src["chin"]) > 0.85


# --------------------------------------------------------------------------- start-up
def test_saved_warp_tables_load_without_locating_pixels(tmp_path, monkeypatch, sparse):
    from aamcore.model import warp
    from aamcore.model.aam import AAM

    aam = sparse.target
    path = aam.save(tmp_path / "t.aam.npz")

    def boom(*a, **k):
        raise AssertionError("warp tables were rebuilt on load")

    monkeypatch.setattr(warp, "_locate", boom)
    loaded = AAM.load(path)
    assert np.array_equal(loaded.reference.mask, aam.reference.mask)
    assert np.array_equal(loaded.reference.pixel_triangle, aam.reference.pixel_triangle)
    assert np.array_equal(loaded.reference.barycentric, aam.reference.barycentric)
    for a, b in zip(loaded.levels, aam.levels, strict=False):
        assert np.array_equal(a.reference.pixel_triangle, b.reference.pixel_triangle)
    img = td.scene(0)[0]
    pts = td.scene(0)[1]
    assert np.array_equal(loaded.reference.warp_to_reference(img, pts), aam.reference.warp_to_reference(img, pts))


def test_transfer_path_imports_neither_scipy_nor_sklearn():
    code = ("import sys, aamcore.cli.main, aamcore.steps.transfer, aamcore.transfer.synthesis, "
            "aamcore.transfer.render, aamcore.mapping.base, aamcore.transfer.blending, aamcore.model.aam, "
            "aamcore.io.video.reader\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'sklearn'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --------------------------------------------------------------------------- mouth width
def _with_option(sparse, unseen, scene_clip, **option):
    """``(variant Transfer, source signals, mapped result's, variant result's)``."""
    import copy

    variant = copy.copy(sparse)
    for k, v in option.items():
        setattr(variant, k, v)
    src = signals(unseen[1], extra=True)
    mapped, ours = (signals(_result_shapes(t, unseen, scene_clip[1]), extra=True) for t in (sparse, variant))
    return variant, src, mapped, ours


def test_geometric_mouth_width_follows_the_source_and_keeps_lips_and_chin(sparse, unseen, scene_clip):
    geo, src, mapped, ours = _with_option(sparse, unseen, scene_clip, mouth_width="geometric")

    def r(a, b):
        return np.corrcoef(a, b)[0, 1]

    # The width moves with the source's, at the source's amplitude (the mapped width moves
    # at about half of it: too little for a landmarker on the video to see).
    assert r(ours["width"], src["width"]) >= r(mapped["width"], src["width"]) - 0.01
    assert r(ours["width"], src["width"]) > 0.7
    assert 0.7 < ours["width"].std() / src["width"].std() < 1.3
    assert ours["width"].std() > 1.3 * mapped["width"].std()
    # The inner-lip opening, the chin and the jaw's width at the mouth's level (4-12: the
    # face outline an independent landmarker's chin follows) stay what the mapping gave.
    ours["jaw"], mapped["jaw"] = (_jaw_width(_result_shapes(t, unseen, scene_clip[1])) for t in (geo, sparse))
    for k in ("lip", "chin", "jaw"):
        assert r(ours[k], mapped[k]) > 0.995
        assert np.abs(ours[k] - mapped[k]).max() < 0.1 * np.ptp(mapped[k])


def test_geometric_eye_opening_carries_the_blink_and_keeps_the_brows(sparse, unseen, scene_clip):
    from aamcore.transfer.synthesis import Transfer, TransferError

    geo, src, mapped, ours = _with_option(sparse, unseen, scene_clip, eye_opening="geometric")
    # The eye opening follows the source's closely (mapped: r 0.973) and moves by the
    # source's relative amount (mapped: 0.167 of its mean against the source's 0.227).
    def relative(e):
        return e.std() / e.mean()

    assert np.corrcoef(ours["eye"], src["eye"])[0, 1] > 0.985
    assert abs(relative(ours["eye"]) / relative(src["eye"]) - 1) < 0.1
    assert abs(blink_closure(ours["eye"]) - blink_closure(src["eye"])) < 0.1
    # Each eye follows its own: the difference between the two eyes' openings follows the
    # source's (a wink stays a wink; mapped: r 0.007, one measure of both eyes: 0.13).
    def eyes(p):
        iod = np.linalg.norm(p[:, 45] - p[:, 36], axis=1)
        lids = [np.linalg.norm(p[:, a] - p[:, b], axis=1) for a, b in ((37, 41), (38, 40), (43, 47), (44, 46))]
        return (lids[0] + lids[1]) / 2 / iod, (lids[2] + lids[3]) / 2 / iod

    (sr, sl), (rr, rl) = eyes(unseen[1]), eyes(_result_shapes(geo, unseen, scene_clip[1]))
    assert np.corrcoef(rr, sr)[0, 1] > 0.97 and np.corrcoef(rl, sl)[0, 1] > 0.97
    assert np.corrcoef(rr - rl, sr - sl)[0, 1] > 0.3
    # The brows stay what the mapping gave (the step moves the lids, not the brows).
    assert np.corrcoef(ours["brow"], mapped["brow"])[0, 1] > 0.99
    assert np.abs(ours["brow"] - mapped["brow"]).max() < 0.15 * np.ptp(mapped["brow"])
    # A mapped transfer is left as it is, and an unknown choice is refused.
    assert sparse.eye_opening == "mapped"
    with pytest.raises(TransferError, match="eye_opening"):
        Transfer(sparse.source, sparse.target, sparse.maps, sparse.source_ratio, sparse.target_ratio,
                 eye_opening="open")


def test_geometric_width_never_leaves_the_model(sparse, unseen):
    # A target of few annotations (wild d12: 19) has a lower face of four modes, held by
    # four measures: the least-norm step for a small change of width was 10-40 standard
    # deviations, clipped per mode to a torn face. Here the demo target's lower model cut
    # to four modes: the step is shortened along its own direction instead.
    import copy
    import dataclasses

    from aamcore.transfer import synthesis as syn

    target = copy.copy(sparse.target)
    k = 4
    target.lower = dataclasses.replace(target.lower, components=target.lower.components[:k],
                                       eigenvalues=target.lower.eigenvalues[:k])
    geo = syn._MouthGeometry(sparse.source, target, sparse.source_ratio, sparse.target_ratio)
    sd = np.sqrt(target.lower.eigenvalues)
    raw_out, changed = 0, 0
    for prm in unseen[2]:
        f = lower_factor(prm, sparse.source_ratio, sparse.factor_range)
        u2 = sparse._predict("u", prm.u)
        l2 = np.clip(sparse._predict("l", prm.l)[:k], -3 * sd, 3 * sd)
        vals, J = geo._tgt_lower.measures(l2, geo._combine)
        want = geo.wanted(prm.u, prm.l, f) * geo._norm(geo._tgt_eyes(u2)) / geo.tgt_ratio
        d = np.zeros(len(vals))
        d[0] = want - vals[0]
        JL = J * target.lower.eigenvalues
        raw = l2 + JL.T @ np.linalg.lstsq(JL @ J.T, d, rcond=1e-10)[0]
        raw_out += int(np.any(np.abs(raw) > 3 * sd + 1e-9))
        ours = geo.corrected(prm.u, prm.l, f, u2, l2)
        assert np.all(np.abs(ours) <= 3 * sd + 1e-9)
        # The same direction: a part of the raw step, so the held measures stay as mapped
        # to first order, and the width moves towards the wanted one, never away.
        step, full = ours - l2, raw - l2
        alpha = float(step @ full / max(full @ full, 1e-300))
        assert -1e-9 <= alpha <= 1 + 1e-9 and np.allclose(step, alpha * full, atol=1e-9 * (1 + np.abs(full).max()))
        new = geo._tgt_lower.measures(ours, geo._combine)[0]
        assert abs(new[0] - want) <= abs(vals[0] - want) + 1e-9
        changed += int(alpha < 1 - 1e-9)
    # The case is there: unbounded, the step leaves the model on many frames.
    assert raw_out >= 10 and changed == raw_out, (raw_out, changed)


def test_the_width_is_left_as_mapped_where_the_target_can_only_widen_its_whole_face(sparse, unseen):
    # Onto wild d12 (four lower modes, 19 annotations) the geometric width moved the face
    # outline a median 0.34 eye distances from the scene's (mapped: 0.11): the model could
    # widen the mouth only by moving every mode. width_holding_cost tells such a model.
    import copy
    import dataclasses

    from aamcore.steps.transfer import GEOMETRIC_MAX_COST, default_mouth_width
    from aamcore.transfer import synthesis as syn

    def cut(k):
        t = copy.copy(sparse.target)
        t.lower = dataclasses.replace(t.lower, components=t.lower.components[:k], eigenvalues=t.lower.eigenvalues[:k])
        return t

    def outline_move(target):
        """Median over the unseen clip of the largest move of the lower face's outline (3-13)
        the geometric step makes, over that outline's width, in the lower model's frame."""
        k = target.lower.n_modes
        geo = syn._MouthGeometry(sparse.source, target, sparse.source_ratio, sparse.target_ratio)
        sd = np.sqrt(target.lower.eigenvalues)
        jaw = [int(np.flatnonzero(np.asarray(target.lower_index) == i)[0]) for i in range(3, 14)]
        moves = []
        for prm in unseen[2]:
            f = lower_factor(prm, sparse.source_ratio, sparse.factor_range)
            u2 = sparse._predict("u", prm.u)
            l2 = np.clip(sparse._predict("l", prm.l)[:k], -3 * sd, 3 * sd)
            a, b = target.lower.instance(l2)[jaw], target.lower.instance(geo.corrected(prm.u, prm.l, f, u2, l2))[jaw]
            moves.append(np.linalg.norm(b - a, axis=1).max() / np.linalg.norm(a[-1] - a[0]))
        return float(np.median(moves))

    full, four = sparse.target, cut(4)
    assert syn.width_holding_cost(full) < 3 and default_mouth_width("sparse", full) == "geometric"
    assert syn.width_holding_cost(four) > 2 * GEOMETRIC_MAX_COST
    assert default_mouth_width("sparse", four) == "mapped"
    # What the cost stands for: the same width correction moves the outline far more.
    assert outline_move(four) > 3 * outline_move(full), (outline_move(four), outline_move(full))
    # Theobald and the mean predictor stay mapped whatever the model.
    assert default_mouth_width("theobald", full) == default_mouth_width("mean", full) == "mapped"


def _jaw_width(points):
    """Jaw width 4-12 over the outer eye-corner distance, per frame."""
    p = np.asarray(points)
    return np.linalg.norm(p[:, 4] - p[:, 12], axis=1) / np.linalg.norm(p[:, 36] - p[:, 45], axis=1)


def test_mouth_width_is_checked(sparse):
    from aamcore.transfer.synthesis import Transfer, TransferError

    with pytest.raises(TransferError, match="mouth_width"):
        Transfer(sparse.source, sparse.target, sparse.maps, 1.0, 1.0, mouth_width="wide")


# --------------------------------------------------------------------------- lower-face ratio in the model
def test_model_keeps_its_training_lower_ratio(tmp_path, monkeypatch):
    from aamcore.model.aam import AAM
    from aamcore.steps import transfer as steps
    from aamcore.transfer.pose import lower_ratios

    s, t = td.subject(td.SOURCE), td.subject(td.TARGET)
    for subj in (s, t):  # built from the annotated frames: their mean ratio, to round-off
        assert subj.aam.lower_ratio_mean == pytest.approx(float(lower_ratios(subj.aam, subj.points).mean()),
                                                          abs=1e-12)
        assert AAM.load(subj.aam.save(tmp_path / "m.aam.npz")).lower_ratio_mean == subj.aam.lower_ratio_mean

    def no_annotations(*a, **k):
        raise AssertionError("annotations were read")

    monkeypatch.setattr(steps, "_models", lambda project: (s.aam, t.aam))
    monkeypatch.setattr(steps, "annotated_shapes", no_annotations)
    assert steps.lower_face_ratios(td.project()) == (s.aam.lower_ratio_mean, t.aam.lower_ratio_mean)

    # A model file written before the ratio was kept loads without it; the transfer then
    # takes it from the subject's annotations, the same value.
    a = s.aam.to_arrays()
    del a["lower_ratio_mean"]
    np.savez(tmp_path / "old.aam.npz", **a)
    old_s = AAM.load(tmp_path / "old.aam.npz")
    assert old_s.lower_ratio_mean is None
    monkeypatch.undo()
    monkeypatch.setattr(steps, "_models", lambda project: (old_s, t.aam))
    got = steps.lower_face_ratios(td.project())
    assert got[0] == pytest.approx(s.aam.lower_ratio_mean, abs=1e-12)


def test_model_members_are_stored_and_deflated_files_still_load(tmp_path):
    import zipfile

    from aamcore.io.atomic import atomic_save_npz
    from aamcore.model.aam import AAM

    aam = td.subject(td.TARGET).aam
    path = aam.save(tmp_path / "m.aam.npz")
    with zipfile.ZipFile(path) as z:  # inflating the texture basis was most of a load
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_STORED}
    old = atomic_save_npz(tmp_path / "old.aam.npz", compress=True, **aam.to_arrays())
    a, b = AAM.load(path), AAM.load(old)
    assert np.array_equal(a.texture.components, b.texture.components)
    assert np.array_equal(a.reference.barycentric, b.reference.barycentric)
    assert a.lower_ratio_mean == b.lower_ratio_mean == aam.lower_ratio_mean


def test_scene_warp_keeps_the_scenes_skin_detail():
    # A sub-pixel move of the landmarks resamples the scene: bilinear weights low-pass it
    # (the Laplacian's variance fell to ~0.45 of the frame's at half a pixel), bicubic not as much.
    for i in (0, 30, 60):
        img, pts = td.scene(i)
        ref = face_sharpness(img, pts)
        new = pts + [0.5, 0.5]
        cubic = face_sharpness(blending.warp_scene(img, pts, new)[0], new) / ref
        linear = face_sharpness(blending.warp_scene(img, pts, new, interpolation=cv2.INTER_LINEAR)[0], new) / ref
        assert cubic > 0.75
        assert cubic > linear + 0.25
        # No move, no change: the warp is the identity inside the box too.
        assert np.array_equal(blending.warp_scene(img, pts, pts)[0], img)


# --------------------------------------------------------------------------- the benchmark's landmarker
def _dlib_side():
    """``benchmarks/_dlib_side.py`` (its dlib imports are lazy: the box rules need numpy only)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "_dlib_side.py"
    spec = importlib.util.spec_from_file_location("_dlib_side", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_landmarker_boxes_follow_the_reference_rule():
    # The reference landmarks' rule: a frame without a detection takes the previous
    # frame's box (the first found before any); with no detection at all, none.
    side = _dlib_side()
    assert side.held_boxes([None, "a", None, None, "b", None]) == ["a", "a", "a", "a", "b", "b"]
    assert side.held_boxes([None, None]) == [None, None]
    # The detector runs on a copy of at most 640 px, never an enlarged one.
    assert side.detection_scale(720, 1280) == 0.5
    assert side.detection_scale(288, 360) == 1.0
    assert side.detection_scale(480, 480) == 1.0


def test_landmarker_dither_is_one_grey_level_and_seeded():
    # The measure's spread (transfer_quality.py "spread") scores copies with one grey
    # level of noise: the same seed gives the same copy, another seed another one, the
    # frame stays 8-bit and contiguous, and no pixel moves by more than a few levels.
    side = _dlib_side()
    img = np.full((40, 50, 3), 128, np.uint8)
    img[0, 0] = 255  # a saturated pixel stays in range
    a, b, c = side.dithered(img, 3), side.dithered(img, 3), side.dithered(img, 4)
    assert a.dtype == np.uint8 and a.flags.c_contiguous and a.shape == img.shape
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    d = a.astype(int) - img
    assert 0.6 < d.std() < 1.4 and np.abs(d).max() <= 6 and abs(d.mean()) < 0.1
    assert a[0, 0, 0] >= 250


# --------------------------------------------------------------------------- large faces
@pytest.fixture(scope="module")
def hd_results(sparse, unseen, scene_clip):
    """The demo's scene scaled x4 (a 1440x1152 frame, eye corners ~300 px apart): every
    10th frame transferred at full resolution and on the reduced copy."""
    import copy

    frames, pts = scene_clip
    full, reduced = copy.copy(sparse), copy.copy(sparse)
    full.work_iod = None
    out = []
    for i in range(0, len(unseen[2]), 10):
        big = cv2.resize(frames[i], None, fx=4, fy=4, interpolation=cv2.INTER_CUBIC)
        p = (pts[i] + 0.5) * 4 - 0.5
        out.append((big, p, full.frame(unseen[2][i], big, p), reduced.frame(unseen[2][i], big, p)))
    return out


def test_a_large_face_is_blended_on_a_reduced_copy_that_looks_the_same(hd_results, sparse):
    assert sparse.work_iod is not None
    for big, p, full, red in hd_results:
        assert np.linalg.norm(full.points[36] - full.points[45]) > 1.8 * sparse.work_iod  # reduced by > 1.8
        assert np.array_equal(full.points, red.points)
        d = np.abs(full.image.astype(np.int16) - red.image.astype(np.int16))
        # The same picture: under half a grey level on average over the face's box, a few
        # levels at most at the eyes' and mouth's edges.
        y0, x0 = np.floor(full.points.min(0)).astype(int)[::-1]
        y1, x1 = np.ceil(full.points.max(0)).astype(int)[::-1]
        assert d[y0:y1, x0:x1].mean() < 0.5, d[y0:y1, x0:x1].mean()
        assert np.percentile(d[y0:y1, x0:x1], 99.9) <= 8
        # Beyond the mask's reach both are the warped scene, bit for bit.
        base, _ = blending.warp_scene(big, p, full.points, sparse.blender.margin)
        far = (full.mask == 0) & (red.mask == 0)
        far = cv2.erode(far.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        assert np.array_equal(red.image[far], base[far]) and np.array_equal(full.image[far], base[far])
        # The result's mask is the full-resolution one, scaled.
        assert np.abs(full.mask - red.mask).mean() < 0.01


def test_a_large_face_keeps_the_scenes_skin_detail_on_the_reduced_copy(hd_results):
    s_full = np.median([face_sharpness(f.image, f.points) for _, _, f, _ in hd_results])
    s_red = np.median([face_sharpness(r.image, r.points) for _, _, _, r in hd_results])
    s_scene = np.median([face_sharpness(b, p) for b, p, _, _ in hd_results])
    # The scene's fine detail (finer than the reduced copy) is put back on the skin.
    assert 0.9 < s_red / s_full < 1.1, (s_red, s_full)
    assert s_red / s_scene >= 0.8, (s_red, s_scene)


def test_faces_below_the_working_size_are_blended_at_full_resolution(rendered, sparse, unseen, scene_clip):
    import copy

    full = copy.copy(sparse)
    full.work_iod = None
    frames, pts = scene_clip
    for r in rendered[0][:3]:
        assert np.linalg.norm(r.points[36] - r.points[45]) < sparse.work_iod
    a = sparse.frame(unseen[2][0], frames[0], pts[0])
    b = full.frame(unseen[2][0], frames[0], pts[0])
    assert np.array_equal(a.image, b.image) and np.array_equal(a.mask, b.mask)


def test_work_iod_is_checked(sparse):
    from aamcore.transfer.synthesis import Transfer, TransferError

    for bad in (0, 3.0, float("nan")):
        with pytest.raises(TransferError, match="work_iod"):
            Transfer(sparse.source, sparse.target, sparse.maps, sparse.source_ratio, sparse.target_ratio,
                     work_iod=bad)
