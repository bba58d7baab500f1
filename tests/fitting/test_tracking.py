"""Tracking whole real clips: accuracy against the reference landmarks, annotations kept."""

from dataclasses import fields

import numpy as np
import pytest

import aam_data as D
from aamcore.errors import ModelError
from aamcore.fitting.measures import nme, summary
from aamcore.fitting.tracking import PARAM_FIELDS, Track, track_clip
from aamcore.io.atomic import atomic_save_npz


def test_track_unseen_clip_sic():
    """An unseen clip, no annotation: starts from a face detection, stays accurate."""
    aam = D.model("s1")
    fr, lm = D.frames("s1", "lrbr4n"), D.landmarks("s1", "lrbr4n")
    tr = track_clip(aam, fr, None, "sic")
    assert tr.points.shape == (len(fr), 68, 2) and tr.algorithm == "sic"
    assert not tr.annotated.any() and not tr.lost.any()
    s = summary(nme(tr.points, lm))
    assert s["mean"] < 0.013 and s["max"] < 0.03, s
    assert tr.u.shape == (len(fr), aam.upper.n_modes) and tr.l.shape == (len(fr), aam.lower.n_modes)
    assert tr.t.shape == (len(fr), aam.texture.n_modes) and tr.sim_lower.shape == (len(fr), 4)
    assert np.isfinite(tr.fit_error).all()


def test_a_tracks_frame_params_are_the_frameparams_fields_of_that_frame():
    assert set(PARAM_FIELDS) <= {f.name for f in fields(Track)}  # the same names, one array per field
    rng = np.random.default_rng(0)
    tr = Track.from_points(rng.normal(size=(3, 68, 2)))
    for k in PARAM_FIELDS:
        setattr(tr, k, rng.normal(size=(3, 5)))
    fp = tr.frame_params(1)
    for k in PARAM_FIELDS:
        np.testing.assert_array_equal(getattr(fp, k), getattr(tr, k)[1])


def test_track_training_clip_keeps_annotations_fast(tmp_path):
    """A training clip with every 5th frame annotated: annotations kept exactly, others fitted."""
    aam = D.model("s1")
    fr, lm = D.frames("s1", "swwj1a"), D.landmarks("s1", "swwj1a")
    ann = {i: lm[i] + 0.25 for i in D.S1_TRAIN_FRAMES}  # shifted: must come back untouched
    tr = track_clip(aam, fr, ann, "fast")
    for i, p in ann.items():
        np.testing.assert_array_equal(tr.points[i], p)
        assert tr.annotated[i]
    free = ~tr.annotated
    assert free.sum() == len(fr) - len(ann)
    s = summary(nme(tr.points[free], lm[free]))
    assert s["mean"] < 0.013 and s["max"] < 0.03, s
    # Round trip through .npz.
    path = atomic_save_npz(tmp_path / "t.npz", **tr.to_arrays())
    with np.load(path) as z:
        back = Track.from_arrays(z)
    np.testing.assert_array_equal(back.points, tr.points)
    np.testing.assert_array_equal(back.annotated, tr.annotated)
    assert back.algorithm == "fast"


def test_divergence_is_reinitialised():
    """A frame whose predecessor's fit is far off still ends near the reference."""
    aam = D.model("s23")
    fr, lm = D.frames("s23", "lrwp9a"), D.landmarks("s23", "lrwp9a")
    # Frame 0 annotated far from the face: frame 1 starts there, diverges, and is re-seeded
    # from a face detection.
    bad = lm[0] + [60.0, 40.0]
    from aamcore.fitting.fitter import fit

    assert nme(fit(aam, fr[1], bad).points, lm[1]) > 0.1  # a plain fit from there is lost
    tr = track_clip(aam, fr[:6], {0: bad}, "sic")
    np.testing.assert_array_equal(tr.points[0], bad)
    e = nme(tr.points[1:], lm[1:6])
    assert (e < 0.03).all(), e


def test_bad_arguments():
    aam = D.model("s23")
    fr = D.frames("s23", "lrwp9a")[:3]
    with pytest.raises(ModelError):
        track_clip(aam, fr, {7: np.zeros((68, 2))})
    with pytest.raises(ModelError):
        track_clip(aam, fr, None, "nope")
    with pytest.raises(ModelError):
        track_clip(aam, [], None)


def test_detect_and_place_on_unseen_frames():
    """The Haar box with the model's calibration puts the mean shape on the face."""
    from aamcore.model.detect import detect_face, place_shape

    aam = D.model("s1")
    fr, lm = D.frames("s1", "bbaf2n"), D.landmarks("s1", "bbaf2n")
    e = []
    for i in range(0, 75, 15):
        box = detect_face(fr[i])
        assert box is not None
        left, top, right, bottom = box
        assert left < lm[i][:, 0].mean() < right and top < lm[i][:, 1].mean() < bottom
        e.append(nme(place_shape(aam.full.mean, box, aam.box_calibration), lm[i]))
    assert max(e) < 0.08, e
    assert detect_face(np.zeros((120, 160, 3), np.uint8)) is None


def test_track_from_a_perturbed_start():
    aam = D.model("s1")
    fr, lm = D.frames("s1", "bbaf2n"), D.landmarks("s1", "bbaf2n")
    init = D.perturb(lm[0], np.random.default_rng(11))
    tr = track_clip(aam, fr[:15], None, "fast", initial_points=init)
    e = nme(tr.points, lm[:15])
    assert e[0] < nme(init, lm[0]) and e.max() < 0.03, e
    with pytest.raises(ModelError):
        track_clip(aam, fr[:2], None, initial_points=np.zeros((5, 2)))


def _jittered(fr, lm, amp=8.0, seed=0):
    """Frames moved by a random similarity per frame (fast head motion), with their landmarks."""
    import cv2

    rng = np.random.default_rng(seed)
    F, L = [], []
    for im, p in zip(fr, lm, strict=True):
        M = cv2.getRotationMatrix2D(tuple(p.mean(0)), rng.uniform(-8, 8), 1.0)
        M[:, 2] += rng.uniform(-amp, amp, 2)
        F.append(cv2.warpAffine(im, M, (im.shape[1], im.shape[0]), borderMode=cv2.BORDER_REPLICATE))
        L.append(p @ M[:, :2].T + M[:, 2])
    return F, np.array(L)


def test_backward_pass_keeps_the_better_fit_of_each_frame():
    """Frames before an annotation are also tracked back from it; each keeps its better fit."""
    aam = D.model("s1")
    F, L = _jittered(D.frames("s1", "lrbr4n")[:31], D.landmarks("s1", "lrbr4n")[:31])
    ann = {i: L[i] for i in (0, 10, 20, 30)}
    fwd = track_clip(aam, F, ann, "sic", backward=0)
    both = track_clip(aam, F, ann, "sic")
    changed = np.abs(both.points - fwd.points).max(axis=(1, 2)) > 0
    assert changed.any()                              # the pass did replace some fits...
    assert (both.score[changed] < fwd.score[changed]).all()   # ...only by better-scoring ones
    np.testing.assert_array_equal(both.score[~changed], fwd.score[~changed])
    for i in ann:
        np.testing.assert_array_equal(both.points[i], L[i])
    # A replaced frame's parameters are those of its new points.
    for i in np.flatnonzero(changed):
        np.testing.assert_allclose(both.l[i], aam.project_frame(F[i], both.points[i]).l)
    free = np.array([i not in ann for i in range(len(F))])
    assert nme(both.points[free], L[free]).mean() <= nme(fwd.points[free], L[free]).mean() + 1e-4


def test_the_backward_pass_holds_at_most_backward_bytes_of_frames(monkeypatch):
    """The backward pass holds its frames in memory: large frames (4K: 25 MB) are held
    fewer, so that memory stays bounded.  A black frame breaks the forward chain, so the
    pass from the next annotation reaches far back; with room for 5 frames the track is
    the one of ``backward=5``, not the unbounded one."""
    import aamcore.fitting.tracking as tracking

    aam = D.model("s1")
    F, L = list(D.frames("s1", "lrbr4n")[:20]), D.landmarks("s1", "lrbr4n")[:20]
    F[4] = np.zeros_like(F[4])
    ann = {0: L[0], 19: L[19]}
    five = track_clip(aam, F, ann, "sic", backward=5)
    unbounded = track_clip(aam, F, ann, "sic")  # backward=BACKWARD_FRAMES (30)
    assert not np.array_equal(five.points, unbounded.points)  # the pass does reach beyond 5 frames
    monkeypatch.setattr(tracking, "BACKWARD_BYTES", 5 * F[0].nbytes + 1)
    budget = track_clip(aam, F, ann, "sic")
    np.testing.assert_array_equal(budget.points, five.points)
    np.testing.assert_array_equal(budget.lost, five.lost)


def test_frames_between_annotations_that_disagree_are_flagged_lost():
    """Two copies of the face side by side: frame 0 annotated on the left one, frame 10 on
    the right one, and in frame 5 only the right one is left.  The forward chain follows
    the left face until frame 5 re-initialises it onto the right one; from frame 10 the
    backward chain follows the right face.  Frames 1-4 get two good-scoring fits on
    different faces, so neither can be trusted: they are flagged lost (before: the
    backward pass stopped where it first agreed, at frame 9, and nothing was flagged);
    frames 5-9, where both chains agree, are not."""
    aam = D.model("s23")
    fr, lm = D.frames("s23", "lrwp9a")[:11], D.landmarks("s23", "lrwp9a")[:11]
    w = fr[0].shape[1]
    two = [np.concatenate([f, f], 1) for f in fr]
    two[5][:, :w] = 128
    right = lm + [w, 0]
    tr = track_clip(aam, two, {0: lm[0], 10: right[10]}, "sic")
    np.testing.assert_array_equal(tr.lost, [False] + [True] * 4 + [False] * 6)
    assert (tr.score[1:5] < 1).all()  # each fit alone looks fine: the score cannot tell
    on_a_face = np.minimum(nme(tr.points, lm), nme(tr.points, right))
    assert (on_a_face < 0.02).all(), on_a_face  # a lost frame still holds a real fit
    assert (nme(tr.points[5:], right[5:]) < 0.02).all()


def test_a_small_model_does_not_call_its_good_fits_lost():
    """An outside check: GRID s2 with 8 annotations of one clip, tracked on another, had 37
    of 75 frames flagged lost at NME ~0.03, and the transfer held a frozen face over
    half the speech.  The score's residual limit was 2x the model's leave-one-out
    residual, which a new clip of the same person passes by 2.0-2.5 (catastrophes: noise,
    black, a frame without a face or a start half a face off score 11-32x)."""
    from aamcore.model.aam import build_aam

    fr, ref = D.frames("s1", "pripzn"), D.landmarks("s1", "pripzn")
    idx = list(range(0, 75, 10))
    aam = build_aam(fr[idx], ref[idx])
    t = track_clip(aam, D.frames("s1", "bbaf2n"))
    e = nme(t.points, D.landmarks("s1", "bbaf2n"))
    assert e.max() < 0.05 and e.mean() < 0.03  # good fits all: none is lost
    assert t.lost.sum() <= 2, (int(t.lost.sum()), np.round(t.score, 2))
