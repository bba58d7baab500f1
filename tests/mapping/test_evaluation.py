"""Leave-one-out with exclusion (aamcore.mapping.evaluation) on real paired parameters
(tests/mapping_data.py)."""

from __future__ import annotations

import numpy as np
import pytest

from aamcore.errors import ModelError
from aamcore.mapping.evaluation import leave_one_out, loo_exclusion_masks, point_rmse, rmse


def test_exclusion_masks_hand_made():
    src = [("a", 0), ("a", 1), ("a", 5), ("b", 1), ("a", 3)]
    tgt = [("t", 0), ("t", 1), ("t", 0), ("t", 2), ("u", 0)]
    m = loo_exclusion_masks(src, tgt, window=2)
    expected = np.array([
        # 0  1  2  3  4
        [1, 1, 1, 0, 0],   # pair 0: a1 within 2 frames, pair 2 shares target t:0
        [1, 1, 0, 0, 1],   # pair 1: a0, a3 within 2
        [1, 0, 1, 0, 1],   # pair 2: target t:0 (pair 0), a3 within 2 of a5
        [0, 0, 0, 1, 0],   # pair 3: other clip, own target
        [0, 1, 1, 0, 1],   # pair 4: a1 and a5 within 2 of a3
    ], dtype=bool)
    np.testing.assert_array_equal(m, expected)
    only_targets = np.eye(5, dtype=bool)
    only_targets[0, 2] = only_targets[2, 0] = True         # window 0: shared target frames only
    np.testing.assert_array_equal(loo_exclusion_masks(src, tgt, window=0), only_targets)


def test_every_learnt_method_beats_mean_in_leave_one_out(data, gp_split):
    args = (data.X, data.Y, data.source_ids, data.target_ids)
    res = {m: leave_one_out(m, *args) for m in ("mean", "ridge", "sparse")}
    # gp: hyperparameters of the split fit held fixed (max_iter=0), posterior recomputed
    # for every held-out pair; a full re-optimisation per pair takes minutes.
    res["gp"] = leave_one_out("convolution_gp", *args, init=gp_split[2].theta_, max_iter=0)
    for m in ("ridge", "sparse", "gp"):
        assert res[m].rmse < 0.75 * res["mean"].rmse, {k: r.rmse for k, r in res.items()}
    # Exclusion is active: shared target frames remove more than the 5-frame window.
    assert res["mean"].n_train.min() < 75 - 5
    # With an identity "reconstruction" the RMSE is the parameter RMSE.
    r = leave_one_out("mean", *args, reconstruct=lambda p: p)
    assert r.rmse == pytest.approx(rmse(r.predictions, data.Y)) == pytest.approx(res["mean"].rmse)


def test_leave_one_out_reconstructed_units(data):
    rec = lambda P: (data.tgt_mean.ravel() + P @ data.tgt_components).reshape(len(P), -1, 2)  # noqa: E731
    r = leave_one_out("mean", data.X, data.Y, data.source_ids, data.target_ids, reconstruct=rec)
    # Orthonormal basis: coordinate RMSE over the 34 points = parameter error norm / sqrt(68).
    per_pair = np.linalg.norm(r.predictions - data.Y, axis=1) / np.sqrt(68)
    np.testing.assert_allclose(r.per_pair, per_pair, rtol=1e-9)
    assert point_rmse(rec(r.predictions), rec(data.Y)) == pytest.approx(np.sqrt(2) * r.rmse)


def test_leave_one_out_with_too_few_training_pairs(data):
    src = [("a", i) for i in range(5)]
    tgt = [("t", 0)] * 5                     # every pair shares one target frame
    with pytest.raises(ModelError, match="leaves 0 pairs"):
        leave_one_out("ridge", data.X[:5], data.Y[:5], src, tgt)
