"""AAM building, projection, save/load and user errors, on the real GRID data."""

import itertools

import numpy as np
import pytest

import aam_data as D
from aamcore.errors import Cancelled, ModelError
from aamcore.model.aam import AAM, FORMAT_VERSION, build_aam


@pytest.mark.parametrize("speaker", ["s1", "s23"])
def test_build_modes_and_variance(speaker):
    aam = D.model(speaker)
    n = aam.n_modes
    assert set(n) == {"full", "upper", "lower", "texture"}
    for k in ("full", "upper", "lower"):
        assert 3 <= n[k] <= 40, n
    assert 10 <= n["texture"] < aam.n_train, n
    assert abs(aam.reference.n_pixels - 9000) < 300
    assert [lv.scale for lv in aam.levels] == [0.5, 1.0]
    for lv in aam.levels:
        assert 10 <= lv.appearance.n_modes < aam.n_train
        assert lv.appearance.n_pixels == lv.reference.n_pixels
    # The colour model keeps 95 % of the training textures' variance.
    images, shapes, _ = D.training_set(speaker)
    tex = np.stack([aam.reference.warp_to_reference(im, s) for im, s in zip(images, shapes, strict=True)])
    x = tex.reshape(len(tex), -1) - aam.texture.mean
    kept = ((x @ aam.texture.components.T) ** 2).sum() / (x**2).sum()
    assert 0.95 <= kept < 0.99, kept


def test_project_frame_then_instance_reproduces_shapes():
    aam = D.model("s1")
    images, shapes, _ = D.training_set("s1")
    fp = aam.project_frame(images[7], shapes[7])
    assert fp.u.shape == (aam.upper.n_modes,) and fp.l.shape == (aam.lower.n_modes,)
    assert fp.t.shape == (aam.texture.n_modes,) and fp.p.shape == (aam.full.n_modes,)
    pts, tex = aam.instance(fp.p, fp.sim_full, fp.t)
    assert np.sqrt(((pts - shapes[7]) ** 2).sum(1).mean()) < 1.0
    up = aam.upper.instance(fp.u, fp.sim_upper)
    lo = aam.lower.instance(fp.l, fp.sim_lower)
    assert np.abs(up - shapes[7][aam.upper_index]).max() < 2.5
    assert np.abs(lo - shapes[7][aam.lower_index]).max() < 2.5
    # Texture reconstruction of a training frame: RMS within a few grey levels.
    real = aam.reference.warp_to_reference(images[7], shapes[7])
    assert np.sqrt(((tex - real) ** 2).mean()) < 6


def test_save_load_round_trip(tmp_path):
    aam = D.model("s23")
    path = aam.save(tmp_path / "s23.npz")
    back = AAM.load(path)
    assert back.n_modes == aam.n_modes
    np.testing.assert_array_equal(back.full.components, aam.full.components)
    np.testing.assert_array_equal(back.reference.mask, aam.reference.mask)
    np.testing.assert_array_equal(back.levels[0].appearance.components, aam.levels[0].appearance.components)


def test_too_few_and_degenerate_frames():
    images, shapes, _ = D.training_set("s1")
    with pytest.raises(ModelError, match="too few"):
        build_aam(images[:2], shapes[:2])
    for bad in (np.full((68, 2), 50.0), np.stack([np.arange(68.0), np.arange(68.0)], 1)):
        s = shapes[:8].copy()
        s[3] = bad
        with pytest.raises(ModelError, match="degenerate"):
            build_aam(images[:8], s)
    s = shapes[:8].copy()
    s[5, 10] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        build_aam(images[:8], s)
    # Shapes that differ only by a similarity carry no non-rigid variation to model.
    with pytest.raises(ModelError, match="do not vary"):
        build_aam(images[:6], np.stack([shapes[0] * (1 + 0.01 * k) + k for k in range(6)]))
    with pytest.raises(ModelError, match="images but"):
        build_aam(images[:6], shapes[:7])


def test_corrupt_foreign_and_newer_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 this is not a zip archive at all")
    with pytest.raises(ModelError, match="bad.npz"):
        AAM.load(bad)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.arange(3))
    with pytest.raises(ModelError, match="not an aamcore"):
        AAM.load(foreign)
    newer = tmp_path / "newer.npz"
    np.savez(newer, format=np.array("aamcore-aam"), format_version=np.array(FORMAT_VERSION + 1))
    with pytest.raises(ModelError, match="newer"):
        AAM.load(newer)
    with pytest.raises(ModelError, match="not found"):
        AAM.load(tmp_path / "missing.npz")


def test_truncated_model_file(tmp_path):
    aam = D.model("s23")
    path = aam.save(tmp_path / "m.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="m.npz"):
        AAM.load(path)


def test_progress_and_cancel():
    images, shapes, _ = D.training_set("s23")
    calls = []
    build_aam(images[:8], shapes[:8], progress=lambda d, t: calls.append((d, t)))
    assert calls[-1][0] == calls[-1][1] and len(calls) >= 8
    assert all(b[0] >= a[0] for a, b in itertools.pairwise(calls))

    def cancel(done, total):
        if done > 3:
            raise Cancelled()

    with pytest.raises(Cancelled):
        build_aam(images[:8], shapes[:8], progress=cancel)
    with pytest.raises(ModelError, match="variance"):
        build_aam(images[:8], shapes[:8], shape_variance=1.5)
    with pytest.raises(ModelError, match="reference_pixels"):
        build_aam(images[:8], shapes[:8], reference_pixels=10)
