"""Fixtures of the mapping tests: the real pairs (tests/mapping_data.py) and one thorough
GP fit, shared by the GP, evaluation and persistence tests (it takes seconds)."""

from __future__ import annotations

import numpy as np
import pytest

from aamcore.mapping.base import make_regressor
from mapping_data import pair_data


@pytest.fixture(scope="session")
def data():
    return pair_data()


def _split(d):
    """Held-out split used for the GP comparison: train on pairs of source frames
    0-49, test on source frames 55-74; training pairs whose target frame is also a
    test target are dropped (the same rule as the leave-one-out exclusion), and the
    5-frame gap keeps neighbouring source frames apart."""
    te = np.arange(55, 75)
    test_targets = {d.target_ids[i] for i in te}
    tr = np.array([i for i in range(50) if d.target_ids[i] not in test_targets])
    return tr, te


@pytest.fixture(scope="session")
def gp_split(data):
    tr, te = _split(data)
    # The thorough setting (restarts, long optimisation): what this comparison is about.
    gp = make_regressor("convolution_gp", restarts=2, max_iter=150).fit(data.X[tr], data.Y[tr])
    ind = make_regressor("independent_gp", restarts=0).fit(data.X[tr], data.Y[tr])
    return tr, te, gp, ind
