"""The whole job on a copy of the demo project, through the CLI, with the measures CLI.md promises.

One session-scoped run (``aamcore run`` then ``aamcore evaluate --json``) feeds every
test here; the thresholds are the issue's targets on the demo data.  Tests that only
read the run use it directly; a test that runs a command which may write into the
project (``transfer``, ``candidates``, ``accept``) gets its own copy (``own_run``), so
no test sees another's changes (the last test checks that).
"""

import hashlib
import json
import shutil
import subprocess
import sys

import av
import numpy as np
import pytest

import repo_data
from aamcore.io.video.reader import VideoReader, VideoWriter, probe, sample_aspect_ratio
from aamcore.project.project import Project


def aamcore(*args, check=True):
    r = subprocess.run([sys.executable, "-m", "aamcore", *map(str, args)], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise AssertionError(f"aamcore {' '.join(map(str, args))} failed:\n{r.stderr}")
    return r


def _digest(root):
    """Every file of a project folder with the sha256 of its content."""
    return {p.relative_to(root): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="session")
def ran(demo_project, tmp_path_factory):
    """(root, run JSON, evaluate JSON) of one run on a demo copy. READ-ONLY: see ``own_run``."""
    root = repo_data.copy_project(demo_project, tmp_path_factory.mktemp("run") / "demo")
    r = aamcore("run", root, "--json")
    ev = aamcore("evaluate", root, "--json", "--plots", root / "plots")
    return root, json.loads(r.stdout), json.loads(ev.stdout)


@pytest.fixture(scope="session")
def ran_digest(ran):
    """The shared run's files as the run left them."""
    return _digest(ran[0])


@pytest.fixture
def own_run(ran, ran_digest, tmp_path):
    """This test's own copy of the run's project (videos linked): free to change."""
    return repo_data.copy_project(ran[0], tmp_path / "demo")


def test_run_exports_every_unseen_clip(ran):
    root, run, _ = ran
    assert sorted(run["videos"]) == sorted(str(root / "exports" / f"{c}_sparse{s}.mp4")
                                           for c in ("bbaf2n", "lrbr4n") for s in ("", "_side-by-side"))
    info = probe(root / "exports" / "bbaf2n_sparse.mp4")
    assert (info.n_frames, info.fps, info.width, info.has_audio) == (75, 25.0, 360, True)
    assert probe(root / "exports" / "bbaf2n_sparse_side-by-side.mp4").width == 720
    assert run["pairs"] == 100


def test_fitting_accuracy_meets_the_targets(ran):
    _, _, ev = ran
    for subject in ("s1", "s23"):
        fit = ev["subjects"][subject]["fit"]
        assert fit["frames"] > 0 and fit["algorithm"] == "sic"
        assert fit["nme_mean"] <= 0.012, fit
        assert fit["nme_p95"] <= 0.02, fit
        assert fit["nme_max"] <= 0.05, fit
    # every s1 frame with a reference that is not an annotation: 600 - 90
    assert ev["subjects"]["s1"]["fit"]["frames"] == 510
    assert ev["subjects"]["s1"]["modes"]["full"] >= 5


def test_mappings_beat_the_mean_predictor(ran):
    _, _, ev = ran
    m = ev["mapping"]
    assert set(m) == {"theobald", "ridge", "sparse", "gp", "mean"}
    for method in ("ridge", "sparse", "gp"):
        assert m[method]["shape_rmse"] < m["mean"]["shape_rmse"], m
        assert m[method]["texture_rmse"] < m["mean"]["texture_rmse"], m
    assert m["sparse"]["shape_rmse"] < m["theobald"]["shape_rmse"]
    assert m["sparse"]["texture_rmse"] < m["theobald"]["texture_rmse"]


def test_dynamics_carry_the_speech(ran):
    _, _, ev = ran
    d = ev["dynamics"]
    assert d["clip"] == "bbaf2n" and d["method"] == "sparse"
    assert d["lip_r"] >= 0.93 and d["eye_r"] >= 0.85, d
    assert d["lip_r"] >= d["by_method"]["mean"]["lip_r"] + 0.1, d
    assert set(d["by_method"]) == {"theobald", "ridge", "sparse", "gp", "mean"}
    assert ev["transfer_fps"] > 0


def test_dynamics_show_the_mouth_width(ran):
    from aamcore.project.project import Project
    from aamcore.steps.transfer import dynamics

    root, _, _ = ran
    d = dynamics(Project.open(root), "bbaf2n", "sparse")
    assert set(d["source"]) == set(d["result"]) == {"eye", "lip", "chin", "width"}
    assert len(d["result"]["width"]) == 75
    # the result's mouth width follows the source's (the mean predictor's does not)
    assert d["width_r"] > 0.6, d["width_r"]
    # what evaluate reports is unchanged
    assert set(d["r"]) == {"lip_r", "eye_r", "chin_r"}


def test_a_scene_whose_outline_the_mapped_face_misses_is_warned_about(ran):
    # Onto a head-shaking target (wild d12) the mapped face's jaw outline was a third of
    # an eye distance from the scene's on most frames, and the scene warp tore the cheek.
    import numpy as np

    from aamcore.project.project import Project
    from aamcore.steps.transfer import OUTLINE_WARN, dynamics, outline_mismatch, outline_warnings

    root, _, _ = ran
    pr = Project.open(root)
    d = dynamics(pr, "bbaf2n", "sparse")
    m = d["outline"]
    assert m.shape == (75,) and np.isfinite(m).all()
    assert np.median(m) < 0.1 and outline_warnings(pr, d) == []  # the demo: 0.047
    # The same result against a scene whose head is turned on a third of the frames: the
    # jaw outline of those frames moved by 0.3 eye distances.
    res = d["result_points"]
    scene = res.copy()
    iod = np.linalg.norm(res[:, 45] - res[:, 36], axis=1)
    turned = np.arange(75) % 3 == 0
    scene[turned, :17, 0] += 0.3 * iod[turned, None]
    m2 = outline_mismatch(res, scene)
    np.testing.assert_allclose(m2[turned], 0.3, rtol=1e-6)
    assert np.all(m2[~turned] == 0)
    [w] = outline_warnings(pr, {**d, "outline": m2})
    assert f"more than {OUTLINE_WARN:g} eye-corner distances" in w and "on 33% of the frames" in w
    assert f"of s23/{d['scene_clip']}" in w and "annotate more s23 frames" in w
    # a still frame is named as such
    assert "of s23/priazn:4" in outline_warnings(pr, {**d, "outline": m2}, onto="priazn:4")[0]


def test_dynamics_hold_lost_frames_as_the_video_does(own_run):
    # A lost scene frame kept the last good head pose in the video but made the dynamics
    # (the Preview's plots) raise; a lost source frame repeats the last good one's face.
    import numpy as np

    from aamcore.project.project import Project
    from aamcore.project.store import load_track, save_track
    from aamcore.steps.transfer import dynamics

    project = Project.open(own_run)
    scene = load_track(project, "s23", "lrwp9a")
    scene.lost[[11, 13]] = True  # odd frames are not annotated
    save_track(project, "s23", "lrwp9a", scene)
    source = load_track(project, "s1", "bbaf2n")
    source.lost[20:22] = True
    save_track(project, "s1", "bbaf2n", source)
    d = dynamics(project, "bbaf2n", "sparse", onto="lrwp9a")
    assert np.isfinite(d["result_points"]).all()
    # the signals are similarity-normalised: a held face gives the same values
    for k in ("eye", "lip", "chin", "width"):
        assert d["result"][k][20] == pytest.approx(d["result"][k][19])
        assert d["result"][k][21] == pytest.approx(d["result"][k][19])
        assert d["result"][k][22] != pytest.approx(d["result"][k][19])


def test_landmarks_read_once_serve_the_checks_and_the_transfer(ran, tmp_path):
    # aamcore transfer reads the clip's and the scene's landmarks once and hands them to
    # dynamics (the outline check) and transfer_clip: what they are given is what they use.
    from aamcore.steps.transfer import MostlyLostError, dynamics, scene_landmarks, tracked_landmarks, transfer_clip

    root, _, _ = ran
    pr = Project.open(root)
    source = tracked_landmarks(pr, "s1", "bbaf2n")
    scene = scene_landmarks(pr, None)
    read = dynamics(pr, "bbaf2n", "sparse")
    given = dynamics(pr, "bbaf2n", "sparse", source=source, scene=scene)
    np.testing.assert_array_equal(given["result_points"], read["result_points"])
    assert given["scene_clip"] == read["scene_clip"] == scene[0]
    # a scene moved 5 px to the right puts the result 5 px to the right
    moved = dynamics(pr, "bbaf2n", "sparse", source=source, scene=(scene[0], None, scene[2] + [5.0, 0.0]))
    np.testing.assert_allclose(moved["result_points"] - read["result_points"], np.broadcast_to([5.0, 0.0], (75, 68, 2)),
                               atol=1e-6)
    # lost scene frames between good ones take the landmarks interpolated between them (a
    # held pose put the face where a moving head had been): as if given those landmarks
    gap = scene[2] + np.where(np.arange(75)[:, None, None] >= 34, [8.0, 0.0], [0.0, 0.0])
    lost = gap.copy()
    lost[30:34] = np.nan
    w = ((np.arange(30, 34) - 29) / 5.0)[:, None, None]
    filled = gap.copy()
    filled[30:34] = (1 - w) * gap[29] + w * gap[34]
    bridged = dynamics(pr, "bbaf2n", "sparse", source=source, scene=(scene[0], None, lost))
    lerped = dynamics(pr, "bbaf2n", "sparse", source=source, scene=(scene[0], None, filled))
    np.testing.assert_allclose(bridged["result_points"], lerped["result_points"], atol=1e-9)
    assert np.abs(bridged["result_points"][32] - read["result_points"][32]).mean() > 2.0  # moved with the head
    # landmarks of another scene or another clip are refused, not used
    from aamcore.errors import AamError

    other = scene_landmarks(pr, "priazn:4")
    with pytest.raises(AamError, match="scene landmarks given are those of 'priazn'"):
        dynamics(pr, "bbaf2n", "sparse", source=source, scene=other)
    with pytest.raises(AamError, match="landmarks given for s1/bbaf2n have 70 frames, the clip 75"):
        transfer_clip(pr, "bbaf2n", tmp_path / "y.mp4", source=(source[0], source[1][:70]), scene=scene)
    # a source whose frames are all lost is refused, though its stored track is good
    lost = (source[0], np.full_like(source[1], np.nan))
    with pytest.raises(MostlyLostError, match="bbaf2n"):
        transfer_clip(pr, "bbaf2n", tmp_path / "x.mp4", source=lost, scene=scene)
    assert not (tmp_path / "x.mp4").exists()


def test_plots_are_written(ran):
    root, _, _ = ran
    names = {p.name for p in (root / "plots").glob("*.png")}
    assert {"loo_errors.png", "mapping_sparse.png", "dynamics_sparse.png"} <= names
    assert all((root / "plots" / n).stat().st_size > 5000 for n in names)


def test_transfer_side_by_side_with_audio(own_run, tmp_path):
    root = own_run
    out = tmp_path / "sbs.mp4"
    r = aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "priazn:10", "--layout", "side-by-side",
                "--landmarks", "--out", out, "--json")
    assert json.loads(r.stdout)["frames"] == 75
    assert json.loads(r.stdout)["variable_frame_rate"] is False  # GRID: 25 frames/s throughout
    assert sample_aspect_ratio(out) == 1
    info = probe(out)
    assert (info.n_frames, info.fps, info.width, info.height, info.has_audio) == (75, 25.0, 720, 288, True)


def test_a_phone_clip_at_a_variable_rate_stays_on_its_sound(own_run, tmp_path):
    # A source clip whose frames 30-32 were dropped while the sound ran on (a phone in low
    # light): added, tracked and transferred through the CLI. Each exported frame is at
    # its source frame's time (frame 30 of the file at 1.32 s, not 1.20 s), and the
    # sound is the clip's 3 s, so the mouth stays on it.
    root = own_run
    kept = np.array([i for i in range(75) if not 30 <= i <= 32])
    frames = repo_data.frames("s1", "bbaf2n")
    phone = tmp_path / "phone.mp4"
    with VideoWriter(phone, 25, (360, 288), audio_from=repo_data.clip_path("s1", "bbaf2n"), times=kept / 25) as w:
        for i in kept:
            w.write(frames[i])
    aamcore("add-clip", root, "--subject", "s1", phone)
    aamcore("track", root, "--subject", "s1", "--clip", "phone")
    out = tmp_path / "out.mp4"
    r = json.loads(aamcore("transfer", root, "--clip", "phone", "--out", out, "--json").stdout)
    assert r["frames"] == 72 and r["variable_frame_rate"] is True
    with VideoReader(out) as v:
        np.testing.assert_allclose(v.frame_times(), kept / 25, atol=1e-3)
    assert probe(out).has_audio
    with av.open(str(out)) as c:
        a = c.streams.audio[0]
        assert abs(float(a.duration * a.time_base) - 3.0) < 0.05


def test_an_export_onto_an_anamorphic_scene_keeps_its_pixels_shape(own_run, tmp_path):
    # A target scene stored anamorphic (pixels 4:3 wide, as HDV's 1440x1080): the result
    # is that scene's picture, so it declares the same pixels; players show it unsqueezed.
    from fractions import Fraction

    root = own_run
    scene = tmp_path / "wide.mp4"
    with VideoWriter(scene, 25, (360, 288), sample_aspect_ratio=Fraction(4, 3)) as w:
        for f in repo_data.frames("s23", "priazn"):
            w.write(f)
    aamcore("add-clip", root, "--subject", "s23", scene)
    aamcore("track", root, "--subject", "s23", "--clip", "wide")
    out = tmp_path / "out.mp4"
    aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "wide", "--out", out)
    assert sample_aspect_ratio(out) == Fraction(4, 3)
    assert probe(out).n_frames == 75


def test_still_scene_is_kept_outside_the_face(own_run, tmp_path):
    """Onto one still frame: far from the face, every output frame is that still."""
    root = own_run
    out = tmp_path / "still.mp4"
    aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "priazn:10", "--out", out)
    p = Project.open(root)
    with VideoReader(p.clip_path("s23", "priazn")) as r:
        still = r[10].astype(int)
    with VideoReader(out) as r:
        frames = [r[i].astype(int) for i in (0, 40, 74)]
    pts = p.annotation("s23", "priazn", 10)
    x0, y0 = pts.min(0) - 25
    x1, y1 = pts.max(0) + 25
    far = np.ones(still.shape[:2], bool)
    far[int(max(y0, 0)):int(y1), int(max(x0, 0)):int(x1)] = False
    for f in frames:
        # H.264 at crf 18: small coding noise only, no face outside the face box
        assert np.abs(f - still)[far].mean() < 3.0
    # inside, the mouth moves: the frames differ where the mouth is
    mouth = pts[48:60]
    (mx0, my0), (mx1, my1) = mouth.min(0).astype(int), mouth.max(0).astype(int) + 1
    region = [f[my0:my1, mx0:mx1] for f in frames]
    assert max(np.abs(region[0] - region[k]).mean() for k in (1, 2)) > 2.0


def test_the_eye_opening_is_a_project_setting_the_transfer_follows(own_run, tmp_path):
    # Where the pairs hold few target blinks (wild d3 onto d18) the user turns on eyes
    # that follow the source: a project setting (the GUI's Preview writes it), which
    # `aamcore transfer` uses unless --eye-opening says otherwise.
    def transfer(name, *extra):
        r = aamcore("transfer", own_run, "--clip", "bbaf2n", "--out", tmp_path / name, "--json", *extra)
        return json.loads(r.stdout)["eye_opening"], (tmp_path / name).read_bytes()

    assert transfer("a.mp4")[0] == "mapped"
    Project.open(own_run).set_setting("eye_opening", "geometric")
    setting, geometric = transfer("b.mp4")
    flag, mapped = transfer("c.mp4", "--eye-opening", "mapped")
    assert (setting, flag) == ("geometric", "mapped")
    assert mapped == (tmp_path / "a.mp4").read_bytes() and geometric != mapped
    # The mean predictor stays the baseline that does not move with the source.
    from aamcore.steps.transfer import prepare_transfer

    pr = Project.open(own_run)
    assert prepare_transfer(pr, "sparse").eye_opening == "geometric"
    assert prepare_transfer(pr, "mean").eye_opening == "mapped"
    bad = aamcore("transfer", own_run, "--clip", "bbaf2n", "--out", tmp_path / "d.mp4", "--eye-opening", "open",
                  check=False)
    assert bad.returncode == 2 and "--eye-opening" in bad.stderr and "'geometric'" in bad.stderr


def test_transfer_errors_are_one_line(own_run):
    root = own_run
    r = aamcore("transfer", root, "--clip", "nope", "--out", "x.mp4", check=False)
    assert r.returncode != 0 and "no clip 'nope'" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = aamcore("transfer", root, "--clip", "bbaf2n", "--method", "magic", "--out", "x.mp4", check=False)
    assert r.returncode != 0 and "magic" in r.stderr and "Traceback" not in r.stderr


def test_accept_pairs_by_hand_and_candidates(own_run):
    root = own_run
    c = json.loads(aamcore("candidates", root, "--json").stdout)
    assert c["source_frames"] == 450 and c["target_frames"] == 150
    assert abs(c["median_count"] - 5) <= 1
    first = next(f for f in c["frames"] if f["candidates"])
    assert len(first["candidates"]) <= 5 and first["count"] >= len(first["candidates"])
    scores = [x["ssim"] for x in first["candidates"]]
    assert scores == sorted(scores, reverse=True) and scores[-1] >= c["delta"]
    best = first["candidates"][0]["target"]
    accepted = json.loads(aamcore("accept", root, "--pair", f"{first['source']}={best}", "--json").stdout)
    assert accepted["manual"] >= 1
    r = aamcore("accept", root, "--pair", "pripzn:3=nowhere:1", check=False)
    assert r.returncode != 0 and "nowhere" in r.stderr
    hows = [x["how"] for x in json.loads((root / "correspondence" / "pairs.json").read_text())["pairs"]]
    assert hows.count("manual") == accepted["manual"]  # stored in this test's copy


def _paired_sources(root) -> set:
    """The source frames of a project's accepted pairs, as the CLI writes frames (``clip:index``)."""
    pairs = json.loads((root / "correspondence" / "pairs.json").read_text())["pairs"]
    return {f"{x['source'][0]}:{x['source'][1]}" for x in pairs}


def test_a_mapping_trained_on_other_pairs_is_said_to_be_stale(own_run, tmp_path):
    from aamcore.project.store import mapping_inputs, mapping_stale
    from aamcore.steps.mappings import train

    root = own_run
    p = Project.open(root)
    assert not any(mapping_stale(p, m) for m in ("sparse", "ridge"))  # trained by the run
    c = json.loads(aamcore("candidates", root, "--json").stdout)
    paired = _paired_sources(root)
    first = next(f for f in c["frames"] if f["candidates"] and f["source"] not in paired)
    before = mapping_inputs(p)  # what a training that started now would read
    aamcore("accept", root, "--pair", f"{first['source']}={first['candidates'][0]['target']}")
    assert mapping_stale(p, "sparse") and mapping_stale(p, "ridge")
    assert not mapping_stale(p, "theobald")  # its maps need no pairs
    # A pair changed while a training ran: its mapping records what it read, so it is stale.
    train(p, ["ridge"], inputs=before)
    assert mapping_stale(p, "ridge")
    r = aamcore("transfer", root, "--clip", "lrbr4n", "--out", tmp_path / "x.mp4", "--json")
    said = [w for w in json.loads(r.stdout)["warnings"] if "mapping was trained before" in w]
    assert said and said[0].startswith("the sparse mapping") and "run 'aamcore train' again" in said[0]
    assert "warning: the sparse mapping was trained before the accepted pairs" in r.stderr
    aamcore("train", root, "--method", "sparse")
    assert not mapping_stale(p, "sparse") and mapping_stale(p, "ridge")


def test_pairs_piled_onto_one_target_frame_are_warned_about(own_run):
    # The d19 -> s18 review: 48 of 103 automatic pairs on one target frame, unsaid. The
    # demo's own pairs spread (largest share 14 %): no warning.
    root = own_run
    r = json.loads(aamcore("accept", root, "--auto", "--json").stdout)
    assert r["warnings"] == [] and r["pairs"] == 100
    c = json.loads(aamcore("candidates", root, "--json").stdout)
    paired = _paired_sources(root)
    free = [f["source"] for f in c["frames"] if f["source"] not in paired][:50]
    assert len(free) == 50
    one = "priazn:30"
    r = aamcore("accept", root, "--pair", *(f"{s}={one}" for s in free), "--json")
    out = json.loads(r.stdout)
    assert len(out["warnings"]) == 1, out
    w = out["warnings"][0]
    assert "of the 150 accepted pairs" in w
    assert "use one s23 frame, priazn:30" in w and "choose again" in w
    assert f"warning: {w}" in r.stderr


def test_auto_accept_with_width_agreement(own_run):
    # docs/MAPPING.md ("Pairs that agree on the mouth width"): on the run's own tracks the
    # default automatic pairs (SSIM alone) agree on the lip opening, not on the mouth width;
    # with WIDTH_AGREEMENT the same source frames get targets whose widths covary.
    from aamcore.correspondence.pairs import WIDTH_AGREEMENT
    from aamcore.steps.correspondence import auto_accept, expression_data
    from aamcore.transfer.dynamics import signals

    project = Project.open(own_run)
    src, tgt = expression_data(project, project.source), expression_data(project, project.target)

    def agreement(accepted):
        i = [src.row(p.source) for p in accepted]
        j = [tgt.row(p.target) for p in accepted]
        a, b = signals(src.points[i], extra=True), signals(tgt.points[j], extra=True)
        return {k: np.corrcoef(a[k], b[k])[0, 1] for k in ("lip", "width", "eye", "chin")}, {p.source for p in accepted}

    plain, plain_src = agreement(auto_accept(project, 100))
    agreed, agreed_src = agreement(auto_accept(project, 100, agreement=WIDTH_AGREEMENT))
    assert agreed_src == plain_src
    assert plain["width"] < 0.65 and agreed["width"] > plain["width"] + 0.1
    assert plain["lip"] > 0.98 and agreed["lip"] > 0.97
    assert agreed["chin"] > plain["chin"] and agreed["eye"] > plain["eye"]


def _one_line(r, *needles):
    assert r.returncode != 0, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    for n in needles:
        assert str(n) in errors[0], (n, r.stderr)
    return errors[0]


def test_transfer_refuses_a_mostly_lost_source_or_scene(own_run, tmp_path):
    """Issue 15: a clip with no trackable face was "transferred" (75 of 75 lost, exit 0)."""
    root = own_run
    out = tmp_path / "out.mp4"
    sideways = repo_data.write_rotated_clip("s1", "bbaf2n", tmp_path / "sideways.mp4")
    aamcore("add-clip", root, "--subject", "s1", sideways)
    tracked = json.loads(aamcore("track", root, "--subject", "s1", "--clip", "sideways", "--json").stdout)
    lost = tracked["subjects"]["s1"]["lost"]
    assert lost > 75 // 2  # the tracker finds no upright face in it (75 of 75 when measured)
    _one_line(aamcore("transfer", root, "--clip", "sideways", "--out", out, check=False),
              f"s1/sideways: {lost} of 75 frames of the source clip are lost", "--allow-lost")
    assert not out.exists()
    # Asked to go on, it does, and says how many frames were lost.
    r = aamcore("transfer", root, "--clip", "sideways", "--out", out, "--allow-lost", "--json")
    assert json.loads(r.stdout)["lost"] == lost and f"{lost} source and 0 scene frames lost" in r.stderr
    assert probe(out).n_frames == 75
    # The scene: a sideways target clip, whole or one frame of it.
    aamcore("add-clip", root, "--subject", "s23", repo_data.write_rotated_clip("s23", "priazn", tmp_path / "scene.mp4"))
    aamcore("track", root, "--subject", "s23", "--clip", "scene")
    out2 = tmp_path / "onto.mp4"
    _one_line(aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "scene", "--out", out2, check=False),
              "s23/scene:", "frames of the scene are lost")
    _one_line(aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "scene:10", "--out", out2, check=False),
              "s23/scene (frame 10): 1 of 1 frames of the scene are lost")
    assert not out2.exists()


def test_evaluate_reports_a_mostly_lost_unseen_clip_instead_of_refusing(own_run, tmp_path):
    """An outside check: ``evaluate`` exited 2 with no JSON because its timing refit lost
    more than half of the first unseen clip, and named an option it does not have."""
    root = own_run
    aside = repo_data.write_rotated_clip("s1", "bbaf2n", tmp_path / "aside.mp4")  # first unseen clip by name
    aamcore("add-clip", root, "--subject", "s1", aside)
    aamcore("track", root, "--subject", "s1", "--clip", "aside")
    r = aamcore("evaluate", root, "--json", check=False)
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stdout)
    assert ev["dynamics"]["clip"] == "aside"
    assert ev["transfer_fps"] > 0


def test_evaluate_prints_every_key_of_the_contract_before_anything_is_measured(tmp_path):
    """CLI.md: evaluate prints *at least* its keys; a new project has none of the measures yet."""
    root = tmp_path / "new"
    aamcore("init", root, "--source", "a", repo_data.clip_path("s1", "pripzn"),
            "--target", "b", repo_data.clip_path("s23", "priazn"), "--link")
    ev = json.loads(aamcore("evaluate", root, "--json").stdout)
    assert {"subjects", "pairs", "mapping", "dynamics", "transfer_fps"} <= set(ev)
    assert ev["pairs"] == 0 and ev["mapping"] is None and ev["dynamics"] is None and ev["transfer_fps"] is None
    assert ev["subjects"]["a"] == {"annotated_frames": 0, "modes": None, "fit": None}


def test_run_says_when_a_video_holds_lost_frames(own_run, tmp_path):
    """An outside check: run's warnings were empty while its video held a frozen face over
    37 of 75 lost frames; only transfer --json said so."""
    from aamcore.io.video.reader import VideoReader

    src = repo_data.clip_path("s1", "bbaf2n")
    dark = tmp_path / "dark.mp4"
    with VideoReader(src) as r:
        frames = list(r.iter_frames())
        fps = r.info.fps
    for i in range(30, 36):  # the lights go out for six frames
        frames[i] = np.zeros_like(frames[i])
    with VideoWriter(dark, fps, (frames[0].shape[1], frames[0].shape[0]), audio_from=src) as w:
        for f in frames:
            w.write(f)
    aamcore("add-clip", own_run, "--subject", "s1", dark)
    out = json.loads(aamcore("run", own_run, "--json").stdout)
    [w] = [w for w in out["warnings"] if w.startswith("s1/dark:")]
    n = int(w.split(":")[1].split()[0])
    assert 6 <= n <= 10 and "of 75 source frames" in w and "build and track again" in w, w


def test_existing_exports_are_replaced_only_with_overwrite(own_run, tmp_path):
    root = own_run
    out = tmp_path / "t.mp4"
    aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "priazn:10", "--out", out)
    first = out.read_bytes()
    out.write_bytes(b"keep me")
    _one_line(aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "priazn:10", "--out", out, check=False),
              out, "exists already", "--overwrite")
    assert out.read_bytes() == b"keep me"
    aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "priazn:10", "--out", out, "--overwrite")
    assert out.read_bytes() == first  # the same result again, byte for byte
    _one_line(aamcore("transfer", root, "--clip", "bbaf2n", "--out", tmp_path, check=False), "must be an .mp4")
    folder = tmp_path / "folder.mp4"
    folder.mkdir()
    _one_line(aamcore("transfer", root, "--clip", "bbaf2n", "--out", folder, check=False), folder, "is a folder")
    # export-landmarks: a file (csv, coco), or a folder that is not empty (pts, ljson)
    csv = tmp_path / "marks.csv"
    aamcore("export-landmarks", root, "--subject", "s1", "--format", "csv", csv)
    csv.write_text("mine\n")
    _one_line(aamcore("export-landmarks", root, "--subject", "s1", "--format", "csv", csv, check=False),
              csv, "exists already")
    assert csv.read_text() == "mine\n"
    aamcore("export-landmarks", root, "--subject", "s1", "--format", "csv", csv, "--overwrite")
    assert csv.read_text().startswith("clip,") or len(csv.read_text()) > 1000
    pts = tmp_path / "pts"
    aamcore("export-landmarks", root, "--subject", "s1", "--format", "pts", pts)
    _one_line(aamcore("export-landmarks", root, "--subject", "s1", "--format", "pts", pts, check=False),
              pts, "not empty")
    aamcore("export-landmarks", root, "--subject", "s1", "--format", "pts", pts, "--overwrite")


def test_a_changed_clip_is_never_used_silently(own_run, tmp_path):
    """Issue 15: a video replaced after tracking was exported with its old track."""
    root = own_run
    for p in (root / "exports").iterdir():  # the copy links the run's videos: make them this copy's own
        if p.is_symlink():
            target = p.resolve()
            p.unlink()
            shutil.copyfile(target, p)
    clip = root / "clips" / "s1" / "bbaf2n.mpg"
    clip.unlink()  # a symlink to the demo's file in this copy: replace the link, never the demo
    shutil.copyfile(repo_data.clip_path("s1", "lrbr4n"), clip)  # another take, same size and length
    out = tmp_path / "o.mp4"
    for args, uses in ((["transfer", root, "--clip", "bbaf2n", "--out", out], "tracks/s1/bbaf2n.npz"),
                       (["track", root, "--subject", "s1", "--clip", "bbaf2n"], "clips/s1/bbaf2n.mpg"),
                       (["export-landmarks", root, "--subject", "s1", "--format", "csv", tmp_path / "m.csv"],
                        "tracks/s1/bbaf2n.npz")):
        _one_line(aamcore(*args, check=False), clip, "clip s1/bbaf2n changed", f"would use {uses}",
                  f"aamcore invalidate {root} --subject s1 --clip bbaf2n")
    assert not out.exists() and not (tmp_path / "m.csv").exists()
    # Another clip's transfer does not depend on it and goes on.
    aamcore("transfer", root, "--clip", "lrbr4n", "--onto", "priazn:10", "--out", tmp_path / "other.mp4")
    # Accepting the change removes what the old video made (its track, its exports), then it works again.
    r = json.loads(aamcore("invalidate", root, "--subject", "s1", "--clip", "bbaf2n", "--json").stdout)
    assert r["changed"] and "tracks/s1/bbaf2n.npz" in r["removed"]
    assert {"exports/bbaf2n_sparse.mp4", "exports/bbaf2n_sparse_side-by-side.mp4"} <= set(r["removed"])
    assert (root / "exports" / "lrbr4n_sparse.mp4").exists()
    aamcore("track", root, "--subject", "s1", "--clip", "bbaf2n")
    aamcore("transfer", root, "--clip", "bbaf2n", "--onto", "priazn:10", "--out", out)
    assert probe(out).n_frames == 75
    # A changed training clip makes the model and every track fitted with it stale.
    train_clip = root / "clips" / "s1" / "pripzn.mpg"
    train_clip.unlink()
    shutil.copyfile(repo_data.clip_path("s1", "swwv9a"), train_clip)
    _one_line(aamcore("build", root, "--subject", "s1", check=False), "clip s1/pripzn changed")
    _one_line(aamcore("transfer", root, "--clip", "bbaf2n", "--out", tmp_path / "o2.mp4", check=False),
              "clip s1/pripzn changed", "would use tracks/s1/bbaf2n.npz")  # fitted with the stale model


def test_a_target_that_never_opens_its_mouth_is_warned_about(ran, own_run, tmp_path):
    """The demo's target covers the source's lip and eye ranges: no warning, in ``run``,
    ``evaluate`` or ``transfer``.  With every target annotation's inner lips closed (the
    footage of someone who never speaks), ``transfer`` says before it starts that the
    result's mouth will barely open, names the subject and the numbers, and goes on."""
    from aamcore.steps.transfer import COVERAGE_WARN, expression_coverage

    _, run, ev = ran
    assert run["warnings"] == []
    cov = ev["coverage"]
    assert cov["warnings"] == [] and min(cov["ratio"]["lip"], cov["ratio"]["eye"]) >= COVERAGE_WARN
    lo, hi = cov["source"]["lip"]
    assert 0 <= lo < 0.03 < hi  # the source speaks: its inner lips open by a tenth of the eye distance
    p = Project.open(own_run)
    assert expression_coverage(p, "bbaf2n")["warnings"] == []
    for clip, i in p.annotated_frames("s23"):
        pts = p.annotation("s23", clip, i).copy()
        pts[[67, 66, 65]] = pts[[61, 62, 63]]  # the inner lower lip onto the upper one
        p.set_annotation("s23", clip, i, pts)
    cov = expression_coverage(p, "bbaf2n")
    assert cov["ratio"]["lip"] == 0 and cov["ratio"]["eye"] >= COVERAGE_WARN
    assert len(cov["warnings"]) == 1 and cov["warnings"][0].startswith("s23 opens the mouth over 0% of the range s1")
    assert "Add s23 footage where the mouth opens" in cov["warnings"][0]
    r = aamcore("transfer", own_run, "--clip", "bbaf2n", "--out", tmp_path / "x.mp4", "--json")
    assert json.loads(r.stdout)["warnings"] == cov["warnings"]
    lines = r.stderr.splitlines()
    warn = [k for k, line in enumerate(lines) if line.startswith("warning: s23 opens the mouth")]
    wrote = [k for k, line in enumerate(lines) if line.startswith("wrote ")]
    assert warn and wrote and warn[0] < wrote[0]  # said before the transfer runs


def test_no_test_changed_the_shared_run(ran, ran_digest):
    # Last in the file: the hand-accepted pair and the transfers above went to copies,
    # so the run every test reads still holds exactly what ``aamcore run`` wrote.
    root, run, _ = ran
    assert _digest(root) == ran_digest
    hows = [x["how"] for x in json.loads((root / "correspondence" / "pairs.json").read_text())["pairs"]]
    assert len(hows) == run["pairs"] == 100 and "manual" not in hows
