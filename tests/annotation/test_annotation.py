"""The annotation loop's algorithms (issue 16): frame selection, carrying points, review order."""

import numpy as np
import pytest

import repo_data
from aamcore.annotation.predict import carry_points, place_mean, subject_mean
from aamcore.annotation.review import worst_first
from aamcore.annotation.select import (
    crop_feature,
    detect_box,
    face_box_track,
    farthest_points,
    kmeans_medoids,
    select_frames,
)
from aamcore.errors import AamError
from aamcore.fitting.measures import nme
from aamcore.fitting.tracking import Track


def _blobs(rng, k=4, per=25, d=10):
    centres = rng.normal(0, 10, (k, d))
    x = np.concatenate([c + rng.normal(0, 0.3, (per, d)) for c in centres])
    return x, np.repeat(np.arange(k), per)


@pytest.mark.parametrize("method", ["kmeans", "fps"])
def test_selection_covers_every_cluster_and_is_deterministic(method):
    x, label = _blobs(np.random.default_rng(0))
    picks = select_frames(x, 4, method=method, seed=3)
    assert sorted(label[picks]) == [0, 1, 2, 3]
    assert picks == select_frames(x, 4, method=method, seed=3)


def test_selection_complements_what_is_chosen():
    x, label = _blobs(np.random.default_rng(1))
    chosen = [0, 25]  # clusters 0 and 1 are annotated already
    for picks in (farthest_points(x, 2, chosen=chosen), kmeans_medoids(x, 2, seed=0, chosen=chosen)):
        assert sorted(label[picks]) == [2, 3]


def test_selection_rejects_bad_arguments():
    with pytest.raises(AamError, match="unknown frame-selection method"):
        select_frames(np.zeros((3, 2)), 2, method="random")
    with pytest.raises(AamError, match="at least 1"):
        select_frames(np.zeros((3, 2)), 0)


def test_face_box_track_fills_from_the_nearest_detection():
    b = face_box_track([None, (0, 0, 10, 10), None, None, (5, 5, 15, 15)])
    assert b[0].tolist() == [0, 0, 10, 10] and b[2].tolist() == [0, 0, 10, 10]
    assert b[3].tolist() == [5, 5, 15, 15]
    assert np.isnan(face_box_track([None, None])).all()


def test_crop_features_tell_an_open_mouth_from_a_closed_one():
    fr, ref = repo_data.frames("s1", "pripzn"), repo_data.reference("s1", "pripzn")
    gap = ref[:, 66, 1] - ref[:, 62, 1]  # inner lips apart
    closed, opened = int(gap.argmin()), int(gap.argmax())
    box = detect_box(fr[0])
    assert box is not None
    f = np.array([crop_feature(fr[i], box) for i in (closed, closed + 1 if closed < 74 else closed - 1, opened)])
    assert f.shape == (3, 24 * 24) and np.allclose(f.mean(1), 0, atol=1e-9)
    assert np.linalg.norm(f[0] - f[2]) > np.linalg.norm(f[0] - f[1])


def test_carry_points_follows_a_moved_face_and_an_opening_mouth():
    fr, ref = repo_data.frames("s1", "pripzn"), repo_data.reference("s1", "pripzn")
    # a shift of the whole frame (the head moved) plus the clip's own change over 10 frames
    j, i = 20, 30
    shifted = np.roll(fr[i], (6, -9), axis=(0, 1))
    truth = ref[i] + [-9, 6]
    rigid = carry_points(fr[j], shifted, ref[j], nonrigid=False)
    full = carry_points(fr[j], shifted, ref[j])
    assert nme(rigid, truth) < 0.03 and nme(full, truth) <= nme(rigid, truth) + 1e-3
    assert nme(ref[j], truth) > 0.1  # the shift alone is far beyond the result
    flat = np.full_like(fr[i], 128)
    assert carry_points(fr[j], flat, ref[j]) is None


def test_subject_mean_is_unit_and_placed_in_a_box():
    ref = repo_data.reference("s1", "pripzn")
    m = subject_mean(ref[:10])
    assert np.allclose(m.mean(0), 0, atol=1e-9) and np.isclose(np.sqrt((m**2).sum(1).mean()), 1)
    pts = place_mean((100, 80, 200, 180), ref[:10])
    assert pts.shape == (68, 2) and (pts[:, 0] > 80).all() and (pts[:, 0] < 220).all()
    assert place_mean((100, 80, 200, 180)).shape == (68, 2)  # the generic face


def test_worst_first_puts_lost_then_high_scores_and_never_annotations():
    n = 6
    t = Track.from_points(np.zeros((n, 68, 2)), lost=[False, False, True, False, False, False])
    t.score = np.array([0.0, 0.9, 2.0, 0.2, 0.95, 0.1])
    t.annotated = np.array([True, False, False, False, False, False])
    u = Track.from_points(np.zeros((3, 68, 2)))
    u.score = np.array([0.99, 0.0, 0.3])
    rows = worst_first({"b": t, "a": u})
    assert [(c, i) for c, i, *_ in rows[:4]] == [("b", 2), ("a", 0), ("b", 4), ("b", 1)]
    assert ("b", 0) not in [(c, i) for c, i, *_ in rows]
    assert rows[0][3] is True
    assert len(worst_first({"b": t}, n=2, skip={("b", 2)})) == 2
    assert worst_first({"b": t}, n=1, skip={("b", 2)})[0][:2] == ("b", 4)


def test_completion_follows_dragged_points():
    from aamcore.annotation.complete import complete_shape, completion_model, simulate_corrections

    ref = repo_data.reference("s1", "pripzn")
    truth = ref[40]
    shown = truth + [5.0, -3.0]
    fixed = np.zeros(68, bool)
    fixed[[36, 45]] = True
    base = shown.copy()
    base[fixed] = truth[fixed]
    # without a model: a similarity; two dragged points take a translated face most of the
    # way (the untouched points keep a little weight: a prediction off in two points only
    # must not jump as a whole)
    got = complete_shape(base, fixed, original=shown)
    np.testing.assert_allclose(got[fixed], truth[fixed])
    assert np.linalg.norm(got - truth, axis=1).mean() < 0.5 * np.hypot(5, 3)
    # with a shape model of the subject the same; nothing fixed: nothing moves
    model = completion_model(ref[::6])
    assert model is not None and completion_model(ref[:0]) is None
    assert completion_model(ref[:2], generic=0) is None and completion_model(ref[:2]) is not None
    assert np.linalg.norm(complete_shape(base, fixed, model, original=shown) - truth, axis=1).mean() < 3.0
    np.testing.assert_array_equal(complete_shape(shown, np.zeros(68, bool), model), shown)
    # the simulated annotator: fewer drags with completion than one per far point
    pts, moves = simulate_corrections(shown, truth, model)
    _, plain = simulate_corrections(shown, truth, complete=False)
    assert np.linalg.norm(pts - truth, axis=1).max() <= 1.5 and moves < plain == 68


def test_a_drag_spreads_to_its_part_beyond_the_model():
    """The dragged point's offset from the model's completion moves its neighbours of
    the same part (the jaw), not the other parts; on demo frames the spread saves drags:
    a mean face on the face's box (no model yet) and a model's completion."""
    from aamcore.annotation.complete import complete_shape, completion_model, simulate_corrections

    ref = repo_data.reference("s1", "pripzn")
    shown = ref[40].copy()
    base = shown.copy()
    fixed = np.zeros(68, bool)
    fixed[8] = True  # the chin, 4 px down
    base[8] += [0.0, 4.0]
    plain = complete_shape(base, fixed, original=shown, spread=0.0)
    got = complete_shape(base, fixed, original=shown)
    moved = np.linalg.norm(got - plain, axis=1)
    assert moved[[7, 9]].min() > 0.1  # the chin's neighbours follow the rest of its offset
    assert moved[17:].max() < 1e-9  # brows, nose, eyes and lips do not
    np.testing.assert_allclose(got[8], base[8])

    model = completion_model(ref[::6])
    drags = {}
    for spread in (0.0, None):
        total_box = total_model = 0
        for i in (3, 17, 33, 52, 71):
            truth = ref[i]
            box = (*truth.min(0), *truth.max(0))
            total_box += simulate_corrections(place_mean(box), truth, spread=spread)[1]
            start = truth + np.random.default_rng(i).normal(0, 1.5, truth.shape)
            total_model += simulate_corrections(start, truth, model, spread=spread)[1]
        drags[spread] = (total_box, total_model)
    assert drags[None][0] < 0.8 * drags[0.0][0]
    assert drags[None][1] <= drags[0.0][1]
    print(drags)


def test_a_few_annotations_complete_better_with_how_faces_vary_in_general():
    """With 1-3 annotations their own PCA (or a similarity) knows little of how the face
    moves; mixing in the generic faces' deviations (dlib's 43, shrunk) saves drags on
    the demo's reference frames predicted by the nearest annotation placed by the best
    similarity (what flow gives at best).  From GENERIC_UNTIL annotations on, the
    subject's own PCA as before."""
    from aamcore.annotation.complete import GENERIC_UNTIL, completion_model, simulate_corrections
    from aamcore.model.shape import align_similarity, apply_similarity

    for speaker, clip in (("s1", "bbaz5s"), ("s23", "priazn")):
        ref = repo_data.reference(speaker, clip)
        for ann in ([10], [10, 60], [10, 35, 60]):
            drags = {}
            for generic in (0.0, None):
                model = completion_model(ref[ann], generic=generic)
                total = 0
                for i in range(0, 75, 4):
                    j = min(ann, key=lambda a: abs(a - i))
                    if i != j:
                        pred = apply_similarity(ref[j], align_similarity(ref[j], ref[i]))
                        total += simulate_corrections(pred, ref[i], model)[1]
                drags[generic] = total
            assert drags[None] < (0.7 if len(ann) < 3 else 0.95) * drags[0.0], (speaker, clip, ann, drags)
    many = ref[:: 75 // GENERIC_UNTIL][:GENERIC_UNTIL]
    a, b = completion_model(many), completion_model(many, generic=0)
    assert a is not None and b is not None
    np.testing.assert_allclose(a.components, b.components)


def test_kmeans_picks_keep_apart_in_time_where_their_cluster_allows():
    x, label = _blobs(np.random.default_rng(1))
    plain = kmeans_medoids(x, 4, seed=0)
    # put the four plain medoids on neighbouring frames, the other frames far apart
    pos = 100.0 + 10.0 * np.arange(len(x))
    pos[plain] = np.arange(4)
    picks = kmeans_medoids(x, 4, seed=0, positions=pos, gap=5)
    assert picks[0] == plain[0] and sorted(label[picks]) == [0, 1, 2, 3]  # one per cluster still
    assert np.diff(np.sort(pos[picks])).min() > 5
    # deterministic; gap 0: the plain medoids
    assert select_frames(x, 4, positions=pos, gap=5) == select_frames(x, 4, positions=pos, gap=5)
    assert kmeans_medoids(x, 4, seed=0, positions=pos, gap=0) == plain
