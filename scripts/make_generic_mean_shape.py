"""Write ``aamcore/generic_shape.py``: a generic 68-point mean face, for subjects with no model yet.

The mean is the generalised-Procrustes mean of the 43 faces of dlib's example imglab
files (``../shared/data/stills/dlib``, Boost licence), scaled to unit RMS radius.
"""

from pathlib import Path

import numpy as np

from aamcore.io.landmarks.dlib_xml import read_dlib_xml
from aamcore.model.shape import generalized_procrustes

ROOT = Path(__file__).resolve().parents[1]
DLIB = ROOT.parent / "shared" / "data" / "stills" / "dlib"

faces = [e.points for f in ("training_with_face_landmarks.xml", "testing_with_face_landmarks.xml")
         for e in read_dlib_xml(DLIB / f)]
result = generalized_procrustes(np.asarray(faces))
aligned, mean = result
mean = mean - mean.mean(0)
# Upright: the outer eye corners (36, 45) on a horizontal line.
dx, dy = mean[45] - mean[36]
c, s = np.cos(-np.arctan2(dy, dx)), np.sin(-np.arctan2(dy, dx))
mean = mean @ np.array([[c, -s], [s, c]]).T
mean /= np.sqrt((mean ** 2).sum(1).mean())
rows = ",\n".join(f"    ({x:.6f}, {y:.6f})" for x, y in mean)
text = f'''"""A generic 68-point mean face (iBUG order, (x, y), unit RMS radius, centred, upright).

Used to place landmarks on a subject that has no model yet (with a face detection).
Made by ``scripts/make_generic_mean_shape.py`` from the {len(faces)} faces of dlib's example
imglab files (Boost licence); do not edit by hand.
"""

import numpy as np

GENERIC_MEAN_SHAPE = np.array([
{rows},
])
'''
(ROOT / "aamcore" / "generic_shape.py").write_text(text)
print(f"wrote aamcore/generic_shape.py from {len(faces)} faces")
