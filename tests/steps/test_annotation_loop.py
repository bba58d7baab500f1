"""The annotation loop's stage logic and commands (issue 16): suggest-frames, predictions in
order (model, flow, detection), worst-first review and ``export-landmarks --worst``."""

import csv
import json

import numpy as np
import pytest

import repo_data
from aamcore.fitting.measures import nme
from aamcore.io.landmarks.csv import CSV_HEADER
from aamcore.project.project import Project
from aamcore.steps.landmarks import SUGGEST_GAP, predict_landmarks, review_frames, suggest_frames, track_subject
from aamcore.steps.models import build_subject
from cli_tool import aamcore


@pytest.fixture()
def fresh(tmp_path):
    """A new project: s1 with two clips and no landmarks at all."""
    return Project.create(tmp_path / "p", source=("s1", [repo_data.clip_path("s1", "pripzn"),
                                                          repo_data.clip_path("s1", "swwv9a")]),
                          target=("s23", [repo_data.clip_path("s23", "priazn")]), link=True)


def test_suggest_frames_spread_over_clips_deterministic_and_complementing(fresh):
    picks = suggest_frames(fresh, "s1", 6, seed=0)
    ids = [(r["clip"], r["frame"]) for r in picks]
    assert len(set(ids)) == 6 and {c for c, _ in ids} == {"pripzn", "swwv9a"}
    assert picks == suggest_frames(fresh, "s1", 6, seed=0)
    assert len(suggest_frames(fresh, "s1", 4, method="fps")) == 4
    # annotate the first two: new suggestions avoid them
    for c, i in ids[:2]:
        fresh.set_annotation("s1", c, i, repo_data.reference("s1", c)[i])
    again = [(r["clip"], r["frame"]) for r in suggest_frames(fresh, "s1", 4, seed=0)]
    assert not set(again) & set(ids[:2])
    # no two suggestions (nor a suggestion and an annotation) are neighbouring frames of a clip
    for got in (ids, ids[:2] + again):
        for a, (c, i) in enumerate(got):
            assert all(c != d or abs(i - j) > SUGGEST_GAP for d, j in got[a + 1:]), got


def test_predictions_in_order_detection_then_flow_then_model(fresh):
    ref = repo_data.reference("s1", "pripzn")
    s = predict_landmarks(fresh, "s1", "pripzn", 30)
    assert s.kind == "detector" and nme(s.points, ref[30]) < 0.15
    fresh.set_annotation("s1", "pripzn", 25, ref[25])
    s = predict_landmarks(fresh, "s1", "pripzn", 30)
    assert s.kind == "flow" and nme(s.points, ref[30]) < 0.025
    for i in range(0, 75, 8):
        fresh.set_annotation("s1", "pripzn", i, ref[i])
    build_subject(fresh, "s1")
    s = predict_landmarks(fresh, "s1", "pripzn", 30)
    assert s.kind == "aam" and nme(s.points, ref[30]) < 0.025 and 0 <= s.confidence <= 1


def test_review_worst_first_and_export_worst(fresh, tmp_path):
    ref = repo_data.reference("s1", "pripzn")
    for i in range(0, 75, 8):
        fresh.set_annotation("s1", "pripzn", i, ref[i])
    assert review_frames(fresh, "s1") == []  # nothing tracked yet
    build_subject(fresh, "s1")
    tracks = track_subject(fresh, "s1", clips=["pripzn"])
    rows = review_frames(fresh, "s1")
    t = tracks["pripzn"]
    assert len(rows) == int((~t.annotated).sum())
    keys = [(r["lost"], r["score"]) for r in rows]
    assert keys == sorted(keys, key=lambda k: (not k[0], -k[1]))
    assert rows[0]["score"] == pytest.approx(float(t.score[~t.annotated & ~t.lost].max())) or rows[0]["lost"]
    # a frame annotated after the track is not proposed
    fresh.set_annotation("s1", "pripzn", rows[0]["frame"], ref[rows[0]["frame"]])
    assert (rows[0]["clip"], rows[0]["frame"]) not in [(r["clip"], r["frame"]) for r in review_frames(fresh, "s1")]

    out = tmp_path / "worst.csv"
    r = aamcore("export-landmarks", fresh.root, "--subject", "s1", "--format", "csv", out, "--worst", "3", "--json")
    doc = json.loads(r.stdout)
    assert doc["tracked"] == 3 and doc["annotation"] == 0
    expect = [(x["clip"], x["frame"]) for x in review_frames(fresh, "s1", 3)]
    assert [(w["clip"], w["frame"]) for w in doc["worst"]] == expect
    with open(out, newline="") as f:
        rows_csv = list(csv.reader(f))[1:]
    assert [(row[0], int(row[1])) for row in rows_csv] == expect
    # Corrected in another tool (here: moved onto the reference), the file goes back in as
    # it is: its fitted rows become annotations, each on the frame it names.
    for row in rows_csv:
        row[3:] = [f"{v:.3f}" for v in ref[int(row[1])].ravel()]
    with open(out, "w", newline="") as f:
        csv.writer(f).writerows([CSV_HEADER] + rows_csv)
    before = set(fresh.annotated_indices("s1", "pripzn"))
    r = aamcore("import-landmarks", fresh.root, "--subject", "s1", "--clip", "pripzn", out, "--json")
    assert json.loads(r.stdout)["frames"] == sorted(f for _, f in expect)
    assert set(fresh.annotated_indices("s1", "pripzn")) == before | {f for _, f in expect}
    np.testing.assert_allclose(fresh.annotation("s1", "pripzn", expect[0][1]), ref[expect[0][1]], atol=1e-3)
    bad = aamcore("export-landmarks", fresh.root, "--subject", "s1", "--format", "csv", out, "--worst", "0",
                  check=False)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_cli_suggest_frames(fresh):
    r = aamcore("suggest-frames", fresh.root, "--subject", "s1", "-n", "3", "--json")
    doc = json.loads(r.stdout)
    assert doc["subject"] == "s1" and len(doc["frames"]) == 3
    assert doc["frames"] == suggest_frames(fresh, "s1", 3)
    r = aamcore("suggest-frames", fresh.root, "--subject", "s1", "-n", "2", "--method", "fps")
    assert len(r.stdout.strip().splitlines()) == 2 and ":" in r.stdout
    bad = aamcore("suggest-frames", fresh.root, "--subject", "nobody", check=False)
    assert bad.returncode == 2 and "nobody" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
