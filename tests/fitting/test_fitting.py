"""Fitting on real held-out GRID frames from a perturbed start: SIC and the fast fitter."""

import numpy as np
import pytest

import aam_data as D
from aamcore.errors import ModelError
from aamcore.fitting.fitter import FitResult, Fitter, fit
from aamcore.fitting.measures import nme, summary
from aamcore.model.aam import AAM


def _held_out_frames(speaker, per_clip):
    out = []
    for clip, idx in D.held_out(speaker):
        for i in idx[:: max(len(idx) // per_clip, 1)][:per_clip]:
            out.append((clip, i))
    return out


@pytest.mark.parametrize("algorithm", ["sic", "fast"])
@pytest.mark.parametrize("speaker", ["s1", "s23"])
def test_fit_from_perturbed_start(speaker, algorithm):
    aam = D.model(speaker)
    fitter = Fitter(aam, algorithm)
    rng = np.random.default_rng(7)
    start, end = [], []
    for clip, i in _held_out_frames(speaker, 4):
        ref = D.landmarks(speaker, clip)[i]
        init = D.perturb(ref, rng)
        r = fitter.fit(D.frames(speaker, clip)[i], init)
        assert isinstance(r, FitResult) and r.points.shape == (68, 2)
        assert r.n_iters == len(r.errors) > 0
        assert r.p.shape == (aam.full.n_modes,) and r.similarity.shape == (4,)
        start.append(nme(init, ref))
        end.append(nme(r.points, ref))
    start, end = np.array(start), np.array(end)
    s = summary(end)
    assert s["max"] < 0.02, s
    assert s["mean"] < 0.013, s
    assert (end < start).all()


def test_fit_function_and_errors_decrease():
    aam = D.model("s1")
    clip, i = "bbaf2n", 30
    ref = D.landmarks("s1", clip)[i]
    init = D.perturb(ref, np.random.default_rng(3))
    r = fit(aam, D.frames("s1", clip)[i], init, algorithm="sic")
    assert nme(r.points, ref) < 0.02
    # The residual of the last (full-resolution) level ends below where it started.
    last = r.errors[-r.level_iters[-1]:]
    assert last[-1] <= last[0] + 1e-6
    assert r.converged
    with pytest.raises(ModelError):
        fit(aam, D.frames("s1", clip)[i], init, algorithm="nope")
    with pytest.raises(ModelError):
        fit(aam, D.frames("s1", clip)[i], np.full((68, 2), np.nan))


def test_save_load_gives_identical_fits(tmp_path):
    aam = D.model("s23")
    back = AAM.load(aam.save(tmp_path / "s23.npz"))
    clip, i = "lrwp9a", 33
    init = D.perturb(D.landmarks("s23", clip)[i], np.random.default_rng(5))
    img = D.frames("s23", clip)[i]
    for algorithm in ("sic", "fast"):
        a = Fitter(aam, algorithm).fit(img, init)
        b = Fitter(back, algorithm).fit(img, init)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.errors, b.errors)
