"""Write ``aamcore/model/generic_modes.py``: how faces vary about the generic mean face.

The 43 faces of dlib's example imglab files (``../shared/data/stills/dlib``, Boost
licence; the faces of ``scripts/make_generic_mean_shape.py``) are aligned onto
``GENERIC_MEAN_SHAPE`` (generalised Procrustes, unit RMS radius); their deviations from
the mean, less the similarity part, are stored as the rows ``S V^T`` of their SVD (the
modes scaled by their singular values, 99.9 % of the variance): ``R.T @ R`` is the
deviations' scatter matrix.  :func:`aamcore.annotation.complete.completion_model` mixes
them, shrunk, into a subject's few annotations.
"""

from pathlib import Path

import numpy as np

from aamcore.io.landmarks.dlib_xml import read_dlib_xml
from aamcore.model.generic_shape import GENERIC_MEAN_SHAPE
from aamcore.model.shape import align_similarity, apply_similarity, generalized_procrustes, similarity_basis

ROOT = Path(__file__).resolve().parents[1]
DLIB = ROOT.parent / "shared" / "data" / "stills" / "dlib"
VARIANCE = 0.999

faces = np.asarray([e.points for f in ("training_with_face_landmarks.xml", "testing_with_face_landmarks.xml")
                    for e in read_dlib_xml(DLIB / f)], dtype=np.float64)
aligned, _ = generalized_procrustes(faces)
mean = GENERIC_MEAN_SHAPE
aligned = np.array([apply_similarity(a, align_similarity(a, mean)) for a in aligned])
d = (aligned - mean).reshape(len(aligned), -1)
sb = similarity_basis(mean)
d = d - (d @ sb.T) @ sb
_, sv, vt = np.linalg.svd(d, full_matrices=False)
k = int(np.searchsorted(np.cumsum(sv**2) / (sv**2).sum(), VARIANCE) + 1)
rows = sv[:k, None] * vt[:k]
def _row(r):
    lines = [", ".join(f"{v:.5f}" for v in r[i:i + 10]) for i in range(0, len(r), 10)]
    return "    [\n        " + ",\n        ".join(lines) + ",\n    ]"


body = ",\n".join(_row(r) for r in rows)
text = f'''"""How faces vary about ``GENERIC_MEAN_SHAPE``: the deviations of the {len(faces)} faces of
dlib's example imglab files (Boost licence) from their mean, as {k} SVD rows ``S V^T``
(99.9 % of the variance, similarity removed; flattened ``[x0, y0, x1, y1, ...]``, unit
RMS radius).  ``GENERIC_DEVIATIONS.T @ GENERIC_DEVIATIONS`` is their scatter matrix.

Made by ``scripts/make_generic_shape_modes.py``; do not edit by hand.
"""

import numpy as np

#: Faces the deviations come from (the scatter matrix sums over this many).
GENERIC_FACES = {len(faces)}

GENERIC_DEVIATIONS = np.array([
{body},
])
'''
(ROOT / "aamcore" / "model" / "generic_modes.py").write_text(text)
print(f"wrote aamcore/model/generic_modes.py: {k} rows from {len(faces)} faces")
