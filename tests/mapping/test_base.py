"""The mapping protocol (aamcore.mapping.base): registry, persistence, input checks, on
real paired parameters (tests/mapping_data.py).

The data: lower-face PCA parameters of GRID s1 (a = 22) and s23 (b = 8), 75 pairs
(every frame of s1 pripzn with its nearest s23 priazn frame by mouth opening and
width; 27 distinct target frames).
"""

from __future__ import annotations

import numpy as np
import pytest

from aamcore.errors import AamError, ModelError
from aamcore.mapping.base import _CLASSES, METHODS, Regressor, load_regressor, make_regressor, resolve_method
from aamcore.mapping.theobald import theobald_shape_map


def test_data_are_real_and_correlated(data):
    assert data.X.shape == (75, 22) and data.Y.shape == (75, 8)
    assert len(set(data.target_ids)) == 27
    # The leading source and target modes (jaw / mouth opening) are strongly correlated.
    assert abs(np.corrcoef(data.X[:, 0], data.Y[:, 0])[0, 1]) > 0.9


def test_every_method_is_registered():
    # The method modules fill the registry as aamcore.mapping imports them.
    assert sorted(_CLASSES) == sorted(METHODS)
    assert all(_CLASSES[m].method == m for m in METHODS)


# ----------------------------------------------------------------------------- persistence
def test_save_load_round_trip_gives_identical_predictions(data, gp_split, tmp_path):
    tr, te, gp, _ = gp_split
    W = theobald_shape_map(data.src_mean, data.src_components, data.tgt_mean, data.tgt_components)
    regs = {m: make_regressor(m).fit(data.X, data.Y) for m in ("ridge", "sparse", "mean")}
    regs["theobald"] = make_regressor("theobald", W=W).fit(data.X, data.Y)
    regs["convolution_gp"] = gp
    regs["independent_gp"] = make_regressor("independent_gp", restarts=0).fit(data.X[:20, :4], data.Y[:20, :3])
    for m, reg in regs.items():
        path = reg.save(tmp_path / f"{m}.npz")
        back = Regressor.load(path)
        assert back.method == m
        Xq = data.X[te][:, :reg.n_in]
        np.testing.assert_array_equal(back.predict(Xq), reg.predict(Xq))
        for k, v in reg.matrices().items():
            np.testing.assert_allclose(back.matrices()[k], v, rtol=1e-12, atol=1e-15)


def test_corrupt_and_foreign_files_raise_model_error(data, tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ModelError, match="bad.npz"):
        load_regressor(bad)
    with pytest.raises(ModelError, match="not found"):
        load_regressor(tmp_path / "missing.npz")
    np.savez(tmp_path / "foreign.npz", format=np.array("something else"))
    with pytest.raises(ModelError, match="not a mapping file"):
        load_regressor(tmp_path / "foreign.npz")
    arrays = make_regressor("ridge").fit(data.X, data.Y).to_arrays()
    del arrays["W"]
    np.savez(tmp_path / "truncated.npz", **arrays)
    with pytest.raises(ModelError, match="corrupt"):
        load_regressor(tmp_path / "truncated.npz")


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("method", ["ridge", "sparse", "gp", "independent_gp", "mean"])
def test_bad_inputs_raise_model_error(data, method):
    X, Y = data.X[:10], data.Y[:10]
    with pytest.raises(ModelError, match="at least 3"):
        make_regressor(method).fit(X[:2], Y[:2])
    with pytest.raises(ModelError, match="rows"):
        make_regressor(method).fit(X, Y[:9])
    Xn = X.copy()
    Xn[4, 2] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        make_regressor(method).fit(Xn, Y)
    with pytest.raises(ModelError, match="2-D"):
        make_regressor(method).fit(X[:, 0], Y)
    with pytest.raises(ModelError, match="not been fitted"):
        make_regressor(method).predict(X)


def test_wrong_predict_width_unknown_method_and_options(data):
    reg = make_regressor("ridge").fit(data.X, data.Y)
    with pytest.raises(ModelError, match="22 source parameters"):
        reg.predict(data.X[:, :5])
    with pytest.raises(ModelError, match="unknown mapping method"):
        make_regressor("cubic")
    with pytest.raises(ModelError, match="bad option"):
        make_regressor("ridge", alpha=3)
    with pytest.raises(ModelError, match="needs W"):
        make_regressor("theobald").fit(data.X, data.Y)
    assert issubclass(ModelError, AamError)


def test_resolve_method_texture_falls_back_to_sparse():
    assert resolve_method("gp", "lower") == "gp"
    assert resolve_method("gp", "texture") == "sparse"
    assert resolve_method("gp", "texture", gp_texture=True) == "gp"
    assert resolve_method("ridge", "texture") == "ridge"
    with pytest.raises(ModelError):
        resolve_method("gp", "eyes")
