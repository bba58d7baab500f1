"""The safe npz reader gives what ``np.load`` gives, bit for bit, and the model and track
loaders use it (issue 15, item 7).

A first attempt to load models through :func:`aamcore.io.npz.read_npz` changed fits by
~1e-6 px: the reader turned Fortran-ordered members (a model's PCA components) into C
order, so BLAS summed in another order.  These tests pin the layout, dtype and bytes.
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

import aam_data as D
from aamcore.errors import FileFormatError, ModelError
from aamcore.fitting.tracking import Track
from aamcore.io.atomic import npz_bytes
from aamcore.io.npz import NpzFormatError, read_npz
from aamcore.model.aam import AAM


def _same_as_np_load(path):
    with np.load(path, allow_pickle=False) as z:
        want = {k: z[k] for k in z.files}
    got = read_npz(path)
    assert sorted(got) == sorted(want)
    for k, w in want.items():
        g = got[k]
        assert g.dtype == w.dtype and g.shape == w.shape, k
        if g.size:  # the memory layout, not only the values (an empty array's strides are moot)
            assert g.strides == w.strides, k
        assert g.tobytes(order="A") == w.tobytes(order="A"), k
        assert g.flags.writeable, k
    return got


def test_read_npz_keeps_layout_dtype_and_bytes(tmp_path):
    f = tmp_path / "odd.npz"
    rng = np.random.default_rng(0)
    f.write_bytes(npz_bytes(
        fortran=np.asfortranarray(rng.normal(size=(7, 5))),
        big_endian=rng.normal(size=(3, 4)).astype(">f8"),
        big_fortran=np.asfortranarray(rng.normal(size=(4, 6, 2)).astype(">f4")),
        scalar=np.array(3.5), text=np.array("sic"), flags=np.array([True, False]),
        empty=np.zeros((0, 68, 2)), ints=np.arange(12, dtype="<i2").reshape(3, 4)))
    got = _same_as_np_load(f)
    assert got["fortran"].flags.f_contiguous and got["big_endian"].dtype.byteorder == ">"


def test_saved_model_reads_back_identical_through_the_safe_reader(tmp_path):
    aam = D.model("s23")
    path = aam.save(tmp_path / "s23.aam.npz")
    got = _same_as_np_load(path)
    # The members whose layout a plain copy lost: the PCA components.
    assert got["texture_components"].flags.f_contiguous
    back = AAM.load(path)
    for a, b in ((aam.full, back.full), (aam.texture, back.texture)):
        assert a.components.strides == b.components.strides
        np.testing.assert_array_equal(a.components, b.components)


def test_model_loader_refuses_crafted_files_in_one_line(tmp_path):
    aam = D.model("s23")
    arrays = aam.to_arrays()
    bad = tmp_path / "nan.aam.npz"
    comps = arrays["full_components"].copy()
    comps[0, 0] = np.nan
    bad.write_bytes(npz_bytes(**{**arrays, "full_components": comps}))
    with pytest.raises(ModelError, match=r"nan.aam.npz: damaged model file \(member 'full_components' holds NaN"):
        AAM.load(bad)
    pickle = tmp_path / "pickle.aam.npz"
    with zipfile.ZipFile(pickle, "w") as zf:
        import io

        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
        zf.writestr("format.npy", buf.getvalue())
    with pytest.raises(ModelError, match=r"pickle.aam.npz: not a readable model file \(member 'format': holds Python"):
        AAM.load(pickle)
    with pytest.raises(ModelError, match="model file not found"):
        AAM.load(tmp_path / "missing.aam.npz")


def test_track_loader_checks_members_and_frame_count(tmp_path):
    pts = D.landmarks("s1", "pripzn")
    track = Track.from_points(pts)
    path = tmp_path / "t.npz"
    track.save(path)
    back = Track.load(path, n_frames=len(pts))
    np.testing.assert_array_equal(back.points, track.points)
    assert back.points.strides == track.points.strides
    with pytest.raises(NpzFormatError, match=r"t.npz: member .points.: has shape \(75, 68, 2\), expected \(74, 68"):
        Track.load(path, n_frames=74)
    arrays = track.to_arrays()
    path.write_bytes(npz_bytes(**{**arrays, "lost": np.zeros(70, bool)}))
    with pytest.raises(FileFormatError, match=r"member 'lost': has shape \(70,\), expected \(75,\)"):
        Track.load(path)
    path.write_bytes(npz_bytes(**{k: v for k, v in arrays.items() if k != "sim_full"}))
    with pytest.raises(FileFormatError, match="member 'sim_full': missing"):
        Track.load(path)
