"""Piecewise-affine warp on real frames: frame -> reference -> frame round trips."""

import numpy as np
import pytest

import aam_data as D
from aamcore.model.shape import build_shape_model
from aamcore.model.warp import ReferenceFrame


@pytest.fixture(scope="module")
def ref():
    _, shapes, _ = D.training_set("s1")
    return ReferenceFrame.from_mean(build_shape_model(shapes).mean, 9000)


def test_reference_frame(ref):
    assert abs(ref.n_pixels - 9000) < 300
    assert ref.barycentric.shape == (ref.n_pixels, 3)
    np.testing.assert_allclose(ref.barycentric.sum(1), 1, atol=1e-12)
    # Barycentric coordinates reproduce each mask pixel's own position.
    ys, xs = np.nonzero(ref.mask)
    np.testing.assert_allclose(ref.sampling_points(ref.shape), np.stack([xs, ys], 1), atol=1e-9)


def test_identity_warp(ref):
    img = np.random.default_rng(0).integers(0, 255, ref.mask.shape + (3,)).astype(np.uint8)
    tex = ref.warp_to_reference(img, ref.shape)
    np.testing.assert_allclose(tex, img[ref.mask], atol=1e-3)


def test_texture_to_frame_and_back(ref):
    """A real texture warped onto a frame's shape and sampled back matches inside the mask.

    Tolerance: median abs difference < 1.5 and 95th percentile < 6 grey levels (0-255) over
    the mask eroded by 2 px; the loss is two bilinear resamplings of a real face texture.
    """
    fr, lm = D.frames("s1", "bbaf2n"), D.landmarks("s1", "bbaf2n")
    tex = ref.warp_to_reference(fr[10], lm[10])
    target = lm[40] * 1.3 - 20  # a frame at a larger scale than the reference
    img, cover = ref.warp_to_image(tex, target, (400, 460))
    v = target[ref.triangles]
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert abs(cover.sum() - area) < 0.03 * area  # the coverage is the target mesh
    back = ref.warp_to_reference(img, target)
    import cv2
    inner = cv2.erode(ref.mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)[ref.mask]
    d = np.abs(back - tex)[inner]
    assert np.median(d) < 1.5 and np.percentile(d, 95) < 6, (np.median(d), np.percentile(d, 95))
    # The frame round trip: frame -> reference -> same frame reproduces the face region.
    img2, cover2 = ref.warp_to_image(tex, lm[10], fr.shape[1:3])
    d2 = np.abs(img2[cover2] - fr[10][cover2].astype(np.float32))
    assert np.median(d2) < 3, np.median(d2)


def test_mask_order_texture_warps_as_its_extended_reference_image(ref):
    # warp_to_image gathers a mask-order texture straight into the extended reference
    # image; the same texture given as an image takes texture_to_image then extend.
    fr, lm = D.frames("s1", "bbaf2n"), D.landmarks("s1", "bbaf2n")
    tex = ref.warp_to_reference(fr[10], lm[10])
    img = ref.texture_to_image(tex)
    np.testing.assert_array_equal(ref.extend(img)[ref.mask], tex)
    a, ca = ref.warp_to_image(tex, lm[30], fr.shape[1:3])
    b, cb = ref.warp_to_image(img, lm[30], fr.shape[1:3])
    assert np.array_equal(a, b) and np.array_equal(ca, cb)


def test_warp_to_image_of_a_face_beyond_remap_limits():
    """A face covering more than 32767 pixels (480x480 webcam, HD) synthesises: OpenCV's
    remap refuses maps that wide, so the points are folded into rows (issue 13)."""
    import cv2

    from aamcore.model.warp import ReferenceFrame, remap_points

    rng = np.random.default_rng(0)
    img = rng.random((60, 70, 3)).astype(np.float32)
    x = rng.uniform(0, 69, 40000).astype(np.float32)
    y = rng.uniform(0, 59, 40000).astype(np.float32)
    got = remap_points(img, x, y)
    want = np.concatenate([cv2.remap(img, x[None, i:i + 1000], y[None, i:i + 1000], cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)[0] for i in range(0, 40000, 1000)])
    assert got.shape == (40000, 3) and np.allclose(got, want)
    square = np.array([[0, 0], [100, 0], [100, 100], [0, 100], [50, 50]], float)
    ref = ReferenceFrame.from_shape(square, np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]))
    tex = np.full((ref.n_pixels, 3), 200, np.float32)
    out, cover = ref.warp_to_image(tex, square * 3 + 10, (330, 330))
    assert cover.sum() > 32767 and np.allclose(out[cover], 200)


@pytest.mark.parametrize("offset", [(0, 0), (-330, 0), (0, -250), (300, 40), (-900, -900), (2000, 0)],
                         ids=["inside", "left edge", "top edge", "right edge", "far outside", "far right"])
def test_warp_to_reference_samples_only_the_face_box_and_matches_the_whole_frame(ref, offset):
    """Only the face's box is converted to float (an HD frame is not): the samples are the
    ones bilinear sampling of the whole frame gives, bit for bit, also where the face
    leaves the frame (the border rule then sees the same edge)."""
    import cv2

    from aamcore.model.warp import remap_points

    fr, lm = D.frames("s1", "bbaf2n"), D.landmarks("s1", "bbaf2n")
    big = cv2.resize(fr[10], None, fx=3, fy=3, interpolation=cv2.INTER_CUBIC)  # an HD-sized frame
    shape = lm[10] * 3 + offset
    p = ref.sampling_points(shape).astype(np.float32)
    for image in (big, big[..., 1].astype(np.float32)):
        whole = remap_points(image.astype(np.float32), p[:, 0], p[:, 1])
        assert np.array_equal(ref.warp_to_reference(image, shape), whole)
