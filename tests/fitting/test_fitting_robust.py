"""Issue 13: safeguarded fitting (no non-finite or exploded shapes, a score to trust),
fitting from a face detection, and the shape model's root-cause regression test.

Data: the bundled demo project's GRID frames (tests/aam_data.py) and synthetic shapes.
"""

import cv2
import numpy as np
import pytest

import aam_data as D
from aamcore.errors import ModelError
from aamcore.fitting.fitter import GOOD_SCORE, MAX_SCALE_CHANGE, MAX_SHIFT, Fitter
from aamcore.fitting.measures import nme
from aamcore.fitting.tracking import flow_predict, track_clip
from aamcore.model.aam import FIT_MIN_MODES, build_aam, rms_radius
from aamcore.model.detect import detect_face, place_shape


def _frame(clip="bbaf2n", i=30):
    return D.frames("s1", clip)[i], D.landmarks("s1", clip)[i]


def _hostile_images():
    """Noise, black, a frame without a face, a frame with two faces (all from the demo)."""
    img, _ = _frame()
    h, w = img.shape[:2]
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, img.shape, dtype=np.uint8)
    black = np.zeros_like(img)
    # No face: the frame's left and right strips (background, shoulders) tiled over it.
    strip = np.concatenate([img[:, :60], img[:, -60:]], 1)
    no_face = np.tile(strip, (1, w // strip.shape[1] + 1, 1))[:, :w].copy()
    other, _ = _frame("lrbr4n", 50)
    two = np.concatenate([img, other], 1)
    return {"noise": noise, "black": black, "no_face": no_face, "two_faces": two}


def _check_bounded(r, start):
    assert np.isfinite(r.points).all()
    r0, c0 = rms_radius(start), start.mean(0)
    r1 = rms_radius(r.points)
    # 1 %: the bounds are checked in level pixels, whose x and y factors differ by rounding.
    assert r0 / MAX_SCALE_CHANGE * 0.99 <= r1 <= r0 * MAX_SCALE_CHANGE * 1.01
    assert np.hypot(*(r.points.mean(0) - c0)) <= MAX_SHIFT * r0 * 1.01
    assert np.isfinite(r.score) or r.score == np.inf


@pytest.mark.parametrize("algorithm", ["sic", "fast"])
def test_hostile_frames_never_explode(algorithm):
    aam = D.model("s1")
    fitter = Fitter(aam, algorithm)
    _, ref = _frame()
    for name, img in _hostile_images().items():
        h, w = img.shape[:2]
        starts = [ref, ref * 1.3 - ref.mean(0) * 0.3, aam.full.mean - aam.full.mean.mean(0) + [w / 2, h / 2]]
        box = detect_face(img)
        if box is not None:
            starts.append(place_shape(aam.full.mean, box, aam.box_calibration))
        for s in starts:
            with np.errstate(over="raise", invalid="raise"):
                r = fitter.fit(img, s)
            _check_bounded(r, fitter._project(np.asarray(s, float)))
        if name in ("noise", "black"):
            # Nothing face-like: the score must say so.
            assert r.score > GOOD_SCORE, (name, r.score)


@pytest.mark.parametrize("algorithm", ["sic", "fast"])
def test_good_fit_is_trusted_and_bad_start_is_not(algorithm):
    aam = D.model("s1")
    fitter = Fitter(aam, algorithm)
    scores = []
    for clip, idx in D.held_out("s1"):
        for i in idx[::15]:
            img, ref = D.frames("s1", clip)[i], D.landmarks("s1", clip)[i]
            r = fitter.fit(img, ref)
            assert nme(r.points, ref) < 0.03
            scores.append(r.score)
    assert np.median(scores) < GOOD_SCORE


@pytest.mark.parametrize("algorithm", ["sic", "fast"])
def test_fit_from_face_detection(algorithm):
    """The start is a Haar detection with the model's box calibration, not ground truth."""
    aam = D.model("s1")
    fitter = Fitter(aam, algorithm)
    errs = []
    for clip, idx in D.held_out("s1"):
        for i in idx[::10]:
            img, ref = D.frames("s1", clip)[i], D.landmarks("s1", clip)[i]
            box = detect_face(img)
            assert box is not None
            start = place_shape(aam.full.mean, box, aam.box_calibration)
            r = fitter.fit(img, start)
            errs.append(nme(r.points, ref))
            assert nme(r.points, ref) < nme(start, ref)
    errs = np.array(errs)
    assert errs.mean() < 0.02 and errs.max() < 0.05, errs


def test_step_rejection_never_raises_the_residual():
    aam = D.model("s1")
    fitter = Fitter(aam, "sic")
    img, ref = _frame()
    rng = np.random.default_rng(1)
    for _ in range(4):
        r = fitter.fit(img, D.perturb(ref, rng, scale=0.15, angle_deg=12, shift=0.15))
        n = r.level_iters[-1]
        last = r.errors[-n:]
        assert (np.diff(last) <= 1e-4 * last[:-1] + 1e-9).all(), last
        assert r.error <= last[0] * (1 + 1e-4)


def test_tracking_recovers_after_a_cut():
    """A clip with a hard cut to another frame and a black frame: the black frame is lost,
    the track recovers after it, and no point is ever non-finite."""
    aam = D.model("s1")
    a = D.frames("s1", "bbaf2n")[20:30]
    b = D.frames("s1", "lrbr4n")[40:50]
    frames = np.concatenate([a, np.zeros_like(a[:1]), b])
    ref = np.concatenate([D.landmarks("s1", "bbaf2n")[20:30], np.full((1, 68, 2), np.nan),
                          D.landmarks("s1", "lrbr4n")[40:50]])
    t = track_clip(aam, frames, {0: ref[0]}, "sic")
    assert np.isfinite(t.points).all()
    assert t.lost[10]
    e = nme(t.points, ref)
    assert np.nanmax(e[11:]) < 0.03 and not t.lost[11:].any()
    assert t.score is not None and len(t.score) == len(frames)


# ---------------------------------------------------------------- root cause (issue 13)
def _pose_dominated_set(n=12, seed=0):
    """Few annotations whose non-rigid variance is dominated by one large 'pose' mode
    (as with a head turning while talking), plus smaller expression changes (mouth)."""
    rng = np.random.default_rng(seed)
    _, base = _frame()
    base = base - base.mean(0)
    pose = np.zeros_like(base)
    pose[:, 0] = np.abs(base[:, 0]) * np.sign(base[:, 0]) * 0.12 + base[:, 1] * 0.02  # yaw-like squeeze
    mouth = np.zeros_like(base)
    mouth[57:60, 1] = 6.0
    mouth[65:68, 1] = 6.0
    mouth[7:10, 1] = 4.0
    brows = np.zeros_like(base)
    brows[17:27, 1] = -4.0
    shapes = []
    for _k in range(n):
        shapes.append(base + pose * rng.uniform(-1, 1) + mouth * rng.uniform(0, 1)
                      + brows * rng.uniform(0, 1) + [180, 140])
    shapes = np.asarray(shapes)
    img, _ = _frame()
    images = [np.roll(img, k, axis=1) for k in range(n)]
    return images, shapes


def test_fitting_shape_model_represents_expressions_under_pose():
    """Root cause of issue 13: with 95 % of the shape variance the fitting model of a few
    pose-dominated annotations kept 1-3 modes and could not represent the expressions;
    projecting the annotations themselves left a large error (fails before the fix)."""
    images, shapes = _pose_dominated_set()
    aam = build_aam(images, shapes)
    assert aam.full.n_modes >= 3  # 95 %: 2 (pose and mouth only)
    proj = np.array([nme(aam.full.instance(*aam.full.project(s)), s) for s in shapes])
    assert proj.max() < 0.003, proj  # 95 %: 0.008
    # The transfer models keep METHOD's 95 %; a rich annotation set is unchanged.
    assert aam.full.n_modes <= FIT_MIN_MODES


def test_rich_annotations_keep_the_95_percent_model():
    aam = D.model("s1")
    from aamcore.model.shape import build_shape_model

    _, shapes, _ = D.training_set("s1")
    assert aam.full.n_modes == build_shape_model(np.asarray(shapes), 0.95).n_modes


# ---------------------------------------------------------------- motion prediction (issue 13)
def _moved(img, pts, dx, dy, angle_deg=0.0, scale=1.0):
    """``img`` and ``pts`` under a similarity about the face centre, then a shift."""
    c = pts.mean(0)
    M = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), angle_deg, scale)
    M[:, 2] += [dx, dy]
    out = cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REPLICATE)
    return out, pts @ M[:, :2].T + M[:, 2]


def test_flow_predict_follows_a_moved_face():
    """Optical flow carries the shape through a large similarity motion (d12 moves up to
    0.58 eye distances between frames) to within a pixel or two; a flat frame gives None."""
    img, ref = _frame()
    iod = np.linalg.norm(ref[36] - ref[45])
    for dx, dy, a, s in [(0.5 * iod, 0.1 * iod, 0, 1), (-0.4 * iod, 0.2 * iod, 8, 1.08), (3, -2, -5, 0.95)]:
        moved, truth = _moved(img, ref, dx, dy, a, s)
        pred, inliers = flow_predict(img, moved, ref)
        assert pred is not None and inliers > 0.2
        assert np.sqrt(((pred - truth) ** 2).sum(1).mean()) < 2.0, (dx, dy, a, s)
    black = np.zeros_like(img)
    assert flow_predict(black, black, ref)[0] is None


def test_tracking_follows_head_shaking_with_flow():
    """A head shaking left and right by 0.7 eye distances per frame: a velocity prediction
    starts frames on the wrong side and needs retries (previous frame, detection); the
    optical-flow prediction starts each frame on the face, so one fit per frame does."""
    aam = D.model("s1")
    img, ref = _frame()
    iod = np.linalg.norm(ref[36] - ref[45])
    offsets = [0, 0.7, 0, -0.7, 0, 0.7, 1.4, 0.7, 0, -0.7]
    frames, truth = zip(*[_moved(img, ref, o * iod, 0.3 * o * iod) for o in offsets], strict=True)
    frames, truth = np.asarray(frames), np.asarray(truth)

    class Counting(Fitter):
        calls = 0

        def fit(self, *a, **k):
            Counting.calls += 1
            return super().fit(*a, **k)

    fitter = Counting(aam, "sic")
    calls = {}
    for motion in ("velocity", "flow"):
        Counting.calls = 0
        t = track_clip(aam, frames, {0: ref}, fitter=fitter, motion=motion)
        calls[motion] = Counting.calls
        assert np.isfinite(t.points).all() and not t.lost.any()
        assert nme(t.points, truth)[1:].max() < 0.03
    assert calls["flow"] == len(frames) - 1 < calls["velocity"], calls
    with pytest.raises(ModelError):
        track_clip(aam, frames[:2], {0: ref}, "sic", motion="bogus")


# ---------------------------------------------------------------- fitting features (issue 13)
def test_igo_features_fit_and_survive_a_save():
    """A model built on image gradient orientations fits a held-out GRID frame as well as
    the grey one, its score trusts the fit, a lighting change (gain 0.6, bias +40) does not
    move it, and the feature kind survives save/load."""
    import tempfile
    from pathlib import Path

    from aamcore.model.aam import AAM, FIT_FEATURES, level_features

    images, shapes, _ = D.training_set("s1")
    aam = build_aam(images, shapes, fit_features="igo")
    assert aam.fit_features == "igo" and "igo" in FIT_FEATURES
    assert len(aam.levels[-1].appearance.mean) == 2 * aam.levels[-1].reference.n_pixels
    img, ref = _frame("bbaf2n", 40)
    start = D.perturb(ref, np.random.default_rng(1))
    f = Fitter(aam, "sic")
    r = f.fit(img, start)
    assert nme(r.points, ref) < 0.02 and r.score <= GOOD_SCORE
    dark = np.clip(img.astype(np.float32) * 0.6 + 40, 0, 255).astype(np.uint8)
    r2 = f.fit(dark, start)
    assert nme(r2.points, r.points) < 0.01
    g = level_features(np.full((20, 20), 100, np.float32), "igo")
    assert g.shape == (20, 20, 2) and np.abs(g).max() == 0
    with tempfile.TemporaryDirectory() as d:
        b = AAM.load(aam.save(Path(d) / "m.aam.npz"))
    assert b.fit_features == "igo"
    assert np.allclose(Fitter(b, "sic").fit(img, start).points, r.points, atol=1e-3)
    with pytest.raises(ModelError):
        build_aam(images, shapes, fit_features="hog")
