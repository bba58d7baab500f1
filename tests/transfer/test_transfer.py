"""Transfer (METHOD §6) on the demo project: s1 -> s23, pixels and shapes.

The models, pairs and mappings are built once per test session (tests/transfer_data.py):
a few seconds for both AAMs and the sparse mappings.
"""

import itertools

import numpy as np
import pytest

import transfer_data as td
from aamcore.errors import AamError
from aamcore.markup import IBUG68
from aamcore.model.shape import apply_similarity
from aamcore.transfer.composite import composite
from aamcore.transfer.dynamics import correlations, signals
from aamcore.transfer.pose import lower_factor, lower_ratios, rigid_align
from aamcore.transfer.synthesis import Transfer, transfer_frames


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def source():
    return td.subject(td.SOURCE)


@pytest.fixture(scope="module")
def target():
    return td.subject(td.TARGET)


@pytest.fixture(scope="module")
def sparse(source, target):
    return td.transfer("sparse")


@pytest.fixture(scope="module")
def unseen():
    """Frames, reference landmarks and parameters of the unseen clip bbaf2n."""
    return td.unseen()


@pytest.fixture(scope="module")
def scene():
    return td.scene(0)


@pytest.fixture(scope="module")
def results(sparse, unseen, scene):
    return [sparse.frame(p, *scene) for p in unseen[2]]


# --------------------------------------------------------------------------- pixels
def test_result_is_uint8_finite_and_scene_sized(results, scene):
    for r in results[:10]:
        assert r.image.dtype == np.uint8 and r.image.shape == scene[0].shape
        assert np.isfinite(r.points).all() and r.points.shape == (68, 2)
        assert r.mask.dtype == np.float32 and r.mask.shape == scene[0].shape[:2]
        assert np.isfinite(r.mask).all() and r.mask.min() >= 0 and r.mask.max() <= 1


def test_outside_the_warped_box_the_scene_is_untouched(results, sparse, scene):
    # The default blender warps the scene onto the new shape inside a box around the face
    # (aamcore.transfer.blending): everything outside that box is the scene's own, bit for bit.
    from aamcore.transfer.blending import scene_mesh

    img, pts = scene
    for r in results[::7]:
        a = scene_mesh(pts, r.points, sparse.blender.margin, shape=img.shape[:2])[1][68:]
        (x0, y0), (x1, y1) = np.floor(a.min(0)).astype(int), np.ceil(a.max(0)).astype(int) + 1
        out = np.ones(img.shape[:2], bool)
        out[max(y0, 0):y1, max(x0, 0):x1] = False
        assert out.mean() > 0.3
        assert np.array_equal(r.image[out], img[out])
        # ...and the face really was replaced inside.
        inside = r.mask > 0.99
        assert inside.sum() > 2000
        assert np.abs(r.image[inside].astype(int) - img[inside]).mean() > 1


def test_plain_composite_leaves_everything_outside_the_mask(sparse, unseen, scene):
    import copy

    plain = copy.copy(sparse)
    plain.blender = None  # the plain composite of the texture into the untouched scene
    img = scene[0]
    for p in unseen[2][::15]:
        r = plain.frame(p, *scene)
        out = r.mask == 0
        assert out.mean() > 0.7  # the face is a small part of a GRID frame
        assert np.array_equal(r.image[out], img[out])


def test_mask_fades_in_smoothly_and_stays_inside_the_face(results, sparse, scene):
    r = results[10]
    # The blurred mask reaches 1 in the face and has intermediate values: a ramp, not a cut.
    ramp = (r.mask > 0.05) & (r.mask < 0.95)
    assert r.mask.max() == 1 and ramp.sum() > 200
    # The alpha never leaves the face outline the synthesis covers.
    _, cover = sparse.synthesise(np.zeros(sparse.target.texture.n_modes), r.points, scene[0].shape[:2])
    assert not (r.mask[~cover] > 0).any()


def _mouth_box(r, image):
    """Pixels (float RGB) of ``image`` in a box between the inner lips of the synthesised shape."""
    p = r.points
    c = (p[62] + p[66]) / 2
    iod = np.linalg.norm(p[36] - p[45])
    x0, x1 = int(c[0] - 0.15 * iod), int(c[0] + 0.15 * iod)
    y0, y1 = int(c[1] - 0.05 * iod), int(c[1] + 0.05 * iod)
    return image[y0:y1 + 1, x0:x1 + 1].astype(float)


def test_mouth_opens_when_the_source_mouth_opens(results, unseen, scene):
    lip = signals(unseen[1])["lip"]
    o, c = int(np.argmax(lip)), int(np.argmin(lip))
    assert lip[o] > 5 * lip[c]
    res_lip = signals(np.stack([results[o].points, results[c].points]))["lip"]
    assert res_lip[0] > res_lip[1] + 0.08  # outer-eye-corner units: a wide gap
    # Pixels: between the lips, the open mouth shows teeth and cavity instead of red lips...
    box_o, box_c = _mouth_box(results[o], results[o].image), _mouth_box(results[c], results[c].image)
    redness = [(b[..., 0] - b[..., 1]).mean() for b in (box_o, box_c)]
    assert redness[0] < redness[1] - 10
    # ...and differs from the closed-mouth scene far more than the closed result does.
    assert signals(scene[1][None])["lip"][0] < 0.01
    diff = [np.abs(b - _mouth_box(r, scene[0])).mean()
            for b, r in ((box_o, results[o]), (box_c, results[c]))]
    assert diff[0] > 2 * diff[1]


# --------------------------------------------------------------------------- shape
def test_upper_face_is_placed_with_the_scene_similarity(sparse, unseen, scene, results):
    params = unseen[2][5]
    u2, l2, t2, f = sparse.map(params)
    sim = sparse.scene_similarity(scene[1])
    np.testing.assert_allclose(results[5].upper, sparse.target.upper.instance(u2, sim), atol=1e-9)
    np.testing.assert_allclose(results[5].points[IBUG68.upper], results[5].upper, atol=1e-12)


def test_shape_is_the_shape_frame_uses(sparse, unseen, scene, results):
    p = unseen[2][5]
    f = lower_factor(p, sparse.source_ratio)
    assert f == results[5].lower_factor
    np.testing.assert_array_equal(sparse.shape(p.u, p.l, f, sparse.scene_similarity(scene[1])), results[5].points)


def test_halves_join_at_the_three_shared_points(sparse, results):
    up = [int(np.flatnonzero(IBUG68.upper == i)[0]) for i in IBUG68.shared]
    lo = [int(np.flatnonzero(IBUG68.lower == i)[0]) for i in IBUG68.shared]
    for r in results[::5]:
        d = np.linalg.norm(r.lower[lo] - r.upper[up], axis=1)
        iod = np.linalg.norm(r.points[36] - r.points[45])
        assert np.sqrt((d**2).mean()) == pytest.approx(r.join_residual, abs=1e-9)
        assert r.join_residual < 0.02 * iod  # the rigid fit residual: well under a pixel here
        # The rest of the lower face is the placed lower shape.
        only = ~np.isin(IBUG68.lower, IBUG68.shared)
        np.testing.assert_array_equal(r.points[IBUG68.lower[only]], r.lower[only])


def test_lower_face_scale_is_scene_scale_times_target_ratio_times_factor(sparse, unseen, scene):
    import copy

    iso = copy.copy(sparse)
    iso.lower_scale = "isotropic"
    sim = sparse.scene_similarity(scene[1])
    u2, l2, _, _ = sparse.map(unseen[2][0])
    for f in (0.9, 1.0, 1.1):
        _, upper, lower, _ = iso.assemble(u2, l2, f, sim)
        _, s_lower = iso.target.lower.project(lower)
        assert s_lower[0] == pytest.approx(sim[0] * sparse.target_ratio * f, rel=1e-6)
        # The default stretches by f along the face's vertical only: the width stays.
        _, _, ver, _ = sparse.assemble(u2, l2, f, sim)
        _, _, one, _ = sparse.assemble(u2, l2, 1.0, sim)
        e = upper[sparse._up_corners[1]] - upper[sparse._up_corners[0]]
        e = e / np.linalg.norm(e)
        v = np.array([-e[1], e[0]])
        c = one[sparse._lo_shared].mean(0)
        np.testing.assert_allclose((ver - c) @ e, (one - c) @ e, atol=1e-9)
        np.testing.assert_allclose((ver - c) @ v, f * ((one - c) @ v), atol=1e-9)


def test_lower_factor_is_one_on_average_and_grows_with_the_jaw(source, unseen):
    f_train = [lower_factor(p, source.ratio_mean, None) for p in source.params]
    assert np.mean(f_train) == pytest.approx(1.0, abs=1e-12)
    assert lower_ratios(source.aam, source.points).mean() == pytest.approx(source.ratio_mean)
    f = np.array([lower_factor(p, source.ratio_mean) for p in unseen[2]])
    chin = signals(unseen[1])["chin"]
    assert np.corrcoef(f, chin)[0, 1] > 0.5  # the jaw drop elongates the lower face


def test_rigid_align_recovers_rotation_and_translation_at_unit_scale():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 2)) * 10
    b = apply_similarity(a, (1.0, 0.3, 5.0, -2.0))
    np.testing.assert_allclose(rigid_align(a, b), [1.0, 0.3, 5.0, -2.0], atol=1e-12)
    # A scaled target is still fitted at unit scale.
    s = rigid_align(a, apply_similarity(a, (2.0, -0.2, 0, 0)))
    assert s[0] == 1 and s[1] == pytest.approx(-0.2)


# --------------------------------------------------------------------------- dynamics targets
def test_sparse_transfer_carries_the_dynamics_and_beats_the_mean_predictor(source, target, unseen, scene,
                                                                           results):
    mean = Transfer(source.aam, target.aam, td.maps("mean"), source.ratio_mean, target.ratio_mean)
    mres = list(transfer_frames(mean, unseen[2], scene))
    sp = correlations(unseen[1], np.stack([r.points for r in results]))
    mp = correlations(unseen[1], np.stack([r.points for r in mres]))
    assert sp["lip_r"] >= 0.93 and sp["eye_r"] >= 0.85
    assert sp["lip_r"] >= mp["lip_r"] + 0.1
    # The mean predictor keeps only the lower-face scale: the upper face never moves.
    assert np.isnan(mp["eye_r"])
    assert np.ptp(np.stack([r.upper for r in mres]), axis=0).max() < 1e-9


# --------------------------------------------------------------------------- streaming
def test_short_target_clip_is_held_on_its_last_frame(sparse, unseen):
    frames = td.clip_frames(td.TARGET, "priazn")
    pts = td.project().reference_landmarks(td.TARGET, "priazn")
    import copy

    plain = copy.copy(sparse)
    plain.blender = None  # the plain composite: every pixel outside the mask is the scene's
    scene = ((frames[i], pts[i]) for i in range(3))
    out = list(transfer_frames(plain, unseen[2][:6], scene))
    assert len(out) == 6
    for k, r in enumerate(out):
        img = frames[min(k, 2)]
        assert np.array_equal(r.image[r.mask == 0], img[r.mask == 0])


def test_still_scene_and_lazy_stream(sparse, unseen, scene):
    # An endless source: the stream must hand out frames one by one, never gather them.
    endless = itertools.cycle(unseen[2][:4])
    out = list(itertools.islice(transfer_frames(sparse, endless, scene), 9))
    assert len(out) == 9
    np.testing.assert_array_equal(out[0].image, out[4].image)


def test_project_matches_the_model(source, unseen):
    f, p, params = unseen[0][3], unseen[1][3], unseen[2][3]
    ref = source.aam.project_frame(f, p)
    for k in ("u", "l", "p", "sim_upper", "sim_lower"):
        np.testing.assert_allclose(getattr(params, k), getattr(ref, k), atol=1e-9)
    np.testing.assert_allclose(params.t, ref.t, atol=1e-4 * np.abs(ref.t).max())


# --------------------------------------------------------------------------- compositing
def test_composite_alpha_is_zero_outside_and_one_inside():
    import cv2

    scene = np.full((80, 100, 3), 50, np.uint8)
    cover = np.zeros((80, 100), np.uint8)
    cv2.circle(cover, (50, 40), 25, 1, -1)
    cover = cover.astype(bool)
    synth = np.full((80, 100, 3), 300.0)  # out of range on purpose: clipped to 255
    out, alpha = composite(scene, synth, cover, sigma=2.0)
    assert out.dtype == np.uint8
    assert np.array_equal(out[~cover], scene[~cover]) and (alpha[~cover] == 0).all()
    assert alpha[40, 50] == 1 and (out[40, 50] == 255).all()
    row = alpha[40, 25:51]
    assert (np.diff(row) >= -1e-6).all()  # a monotone ramp from the outline inwards
    empty, a0 = composite(scene, synth, np.zeros_like(cover), sigma=2.0)
    assert np.array_equal(empty, scene) and not a0.any()


# --------------------------------------------------------------------------- errors
def test_bad_inputs_raise_one_line_aam_errors(source, target, sparse, unseen, scene):
    with pytest.raises(AamError, match="missing t"):
        Transfer(source.aam, target.aam, {"u": 1, "l": 2}, 1.0, 1.0)
    with pytest.raises(AamError, match="positive"):
        Transfer(source.aam, target.aam, td.maps("sparse"), 0.0, 1.0)
    swapped = dict(td.maps("sparse"), u=td.maps("sparse")["l"])
    with pytest.raises(AamError, match="retrain"):
        Transfer(source.aam, target.aam, swapped, 1.0, 1.0)
    bad = unseen[2][0]
    bad = type(bad)(**{**bad.__dict__, "u": np.full_like(bad.u, np.nan)})
    with pytest.raises(AamError, match="NaN"):
        sparse.frame(bad, *scene)
    with pytest.raises(AamError, match=r"\(68, 2\)"):
        sparse.frame(unseen[2][0], scene[0], scene[1][:10])
    with pytest.raises(AamError, match="uint8"):
        sparse.frame(unseen[2][0], scene[0].astype(float), scene[1])
    with pytest.raises(AamError, match="no frames"):
        list(transfer_frames(sparse, unseen[2][:2], iter([])))


def test_lost_frames_do_not_stop_the_stream(sparse, unseen, scene):
    from aamcore.transfer.synthesis import project_frames

    frames, pts = unseen[0][:6], unseen[1][:6].copy()
    pts[[0, 3]] = np.nan  # lost by the tracker: the first frame and one in the middle
    params = list(project_frames(sparse.source, frames, pts))
    assert params[0] is None and params[3] is None
    out = list(transfer_frames(sparse, params, scene))
    assert len(out) == 6 and all(np.isfinite(r.points).all() for r in out)
    np.testing.assert_array_equal(out[3].image, out[2].image)  # the last good face, held
    # A scene frame without landmarks keeps the last good pose; before any, it passes through.
    img, sp = scene
    nan = np.full_like(sp, np.nan)
    res = list(transfer_frames(sparse, unseen[2][:3], iter([(img, nan), (img, sp), (img, nan)])))
    assert np.array_equal(res[0].image, img) and not res[0].mask.any()
    np.testing.assert_allclose(res[2].upper, sparse.frame(unseen[2][2], img, sp).upper)


def test_bridge_gaps_interpolates_lost_runs_between_good_frames(unseen):
    from aamcore.transfer.synthesis import bridge_gaps

    # Real landmarks of a talking face, the head moving 2 px a frame (a pan: the wild clips'
    # lost frames are on moving heads; on a still GRID head holding and bridging are alike).
    truth = np.asarray(unseen[1][:20], dtype=float) + np.arange(20)[:, None, None] * [2.0, 0.0]
    pts = truth.copy()
    pts[[0, 1]] = np.nan  # before the first good frame: left as it is
    pts[6:11] = np.nan  # a run of five between good frames 5 and 11
    pts[19] = np.nan  # after the last good one: left as it is
    out = bridge_gaps(pts)
    assert np.isnan(out[[0, 1, 19]]).all() and np.isnan(pts[6:11]).all()  # a copy
    for i in range(6, 11):
        w = (i - 5) / 6
        np.testing.assert_allclose(out[i], (1 - w) * truth[5] + w * truth[11])
    np.testing.assert_array_equal(out[2:6], truth[2:6])
    # nearer the truth than holding frame 5
    interp = np.abs(out[6:11] - truth[6:11]).mean()
    held = np.abs(truth[5][None] - truth[6:11]).mean()
    assert interp < held, (interp, held)
    assert bridge_gaps(np.full((3, 68, 2), np.nan)).shape == (3, 68, 2)
