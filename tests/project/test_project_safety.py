"""Project safety (issue 15, project layer): confinement, one writer at a time, clip
checksums, clean-up of temporary files, permissions, the settings schema, safe .npz.

Data: copies of ``projects/demo`` and generated manifests and files only.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import repo_data
from aamcore.errors import AamError, FileFormatError, ProjectError
from aamcore.io.atomic import atomic_copy, atomic_save_npz, atomic_write_text, npz_bytes
from aamcore.io.npz import Member, NpzFormatError, read_npz
from aamcore.project.confine import MAX_NAME, UnsafePathError, is_valid_name
from aamcore.project.lock import ProjectBusyError
from aamcore.project.project import Project

REPO = Path(__file__).resolve().parents[1]


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


def _manifest(root: Path) -> dict:
    return json.loads((root / "project.json").read_text())


def _write_manifest(root: Path, data) -> None:
    (root / "project.json").write_text(json.dumps(data))


def _inside(root: Path, p: Path) -> bool:
    real, r = Path(os.path.realpath(p)), Path(os.path.realpath(root))
    return real == r or r in real.parents


# ----------------------------------------------------------------------------- names on open
@pytest.mark.parametrize(
    "where, bad",
    [
        ("subject", "../../outside/evilsubj"),
        ("subject", "/tmp/abs"),
        ("subject", "a\x00b"),
        ("subject", ".."),
        ("subject", "x" * (MAX_NAME + 1)),
        ("subject", "ünï"),
        ("clip", "../../../outside/victim"),
        ("clip", "/etc/passwd"),
        ("clip", "a/b"),
        ("clip", ".hidden"),
    ],
)
def test_open_refuses_unsafe_names_naming_the_key(demo_copy, where, bad):
    data = _manifest(demo_copy)
    if where == "subject":
        data["subjects"][bad] = data["subjects"].pop("s23")
    else:
        clips = data["subjects"]["s1"]["clips"]
        clips[bad] = clips.pop("pripzn")
    _write_manifest(demo_copy, data)
    with pytest.raises(FileFormatError) as e:
        Project.open(demo_copy)
    msg = str(e.value)
    assert "project.json" in msg and ("subjects key" in msg or "clips key" in msg) and "not a valid" in msg


@pytest.mark.parametrize("file", ["../../../etc/passwd", "/etc/passwd", "clips/s1/../../../x.mpg", "", 7,
                                  "clips\\s1\\x.mpg", "C:/x.mpg", "clips//x.mpg"])
def test_open_refuses_clip_files_outside(demo_copy, file):
    data = _manifest(demo_copy)
    data["subjects"]["s1"]["clips"]["pripzn"]["file"] = file
    _write_manifest(demo_copy, data)
    with pytest.raises(FileFormatError, match=r"subjects\.s1\.clips\.pripzn: file"):
        Project.open(demo_copy)


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda d: d["settings"].update(n_scales="abc"), r"settings\.n_scales = \"abc\": expected an integer"),
        (lambda d: d["settings"].update(reference_pixels=1e13),
         r"settings\.reference_pixels = 10000000000000.0: expected an integer from 100 to 1000000"),
        (lambda d: d.update(settings="garbage"), r"settings = \"garbage\": expected an object"),
        (lambda d: d["settings"].update(shape_variance=0), r"settings\.shape_variance"),
        (lambda d: d["settings"].update(delta=float("nan")), r"settings\.delta"),
        (lambda d: d["settings"].update(fit_algorithm="magic"), r"settings\.fit_algorithm .*'sic'"),
        (lambda d: d["settings"].update(n_scales=True), r"settings\.n_scales"),
        (lambda d: d["subjects"]["s1"].update(role="villain"), r"subjects\.s1\.role"),
        (lambda d: d["subjects"]["s1"].update(reference_frame={"clip": "pripzn", "index": 75}), r"past the end"),
        (lambda d: d["subjects"]["s1"].update(reference_frame={"clip": "nope", "index": 1}), r"not a clip"),
        (lambda d: d["subjects"]["s1"]["clips"]["pripzn"].update(n_frames=-3), r"n_frames -3"),
        (lambda d: d["subjects"]["s1"]["clips"]["pripzn"].update(fps="fast"), r"fps 'fast'"),
        (lambda d: d["subjects"]["s1"]["clips"]["pripzn"].update(sha256="zz"), r"sha256"),
        (lambda d: d["subjects"]["s1"]["clips"]["pripzn"].pop("width"), r"missing 'width'"),
        (lambda d: d.update(subjects=[]), r"subjects = \[\]"),
        (lambda d: d.update(name=5), r"name = 5"),
    ],
)
def test_bad_manifest_values_are_one_clear_error(demo_copy, change, match):
    data = _manifest(demo_copy)
    change(data)
    (demo_copy / "project.json").write_text(json.dumps(data))  # allow_nan: NaN written as NaN
    with pytest.raises(FileFormatError, match=match):
        Project.open(demo_copy)


def test_settings_unknown_keys_are_kept_and_values_normalised(demo_copy):
    data = _manifest(demo_copy)
    data["settings"].update(n_scales=3.0, extra_tool_key={"a": 1})
    _write_manifest(demo_copy, data)
    p = Project.open(demo_copy)
    assert p.settings["n_scales"] == 3 and isinstance(p.settings["n_scales"], int)
    assert p.settings["extra_tool_key"] == {"a": 1}


def test_a_setting_is_changed_checked_and_saved(demo_copy):
    p = Project.open(demo_copy)
    assert p.settings["eye_opening"] == "mapped"  # the default
    p.set_setting("eye_opening", "geometric")
    assert Project.open(demo_copy).settings["eye_opening"] == "geometric"
    before = (demo_copy / "project.json").read_bytes()
    refused = r"settings\.eye_opening = \"wide\": expected one of 'mapped', 'geometric'"
    with pytest.raises(FileFormatError, match=refused):
        p.set_setting("eye_opening", "wide")
    with pytest.raises(AamError, match="unknown setting 'eyes'.*eye_opening"):
        p.set_setting("eyes", "geometric")
    assert (demo_copy / "project.json").read_bytes() == before and p.settings["eye_opening"] == "geometric"


def test_every_setting_is_documented_with_its_default():
    # docs/CLI.md "Project settings" is where users look up what project.json may hold.
    from aamcore.project.project import DEFAULT_SETTINGS
    from aamcore.project.settings import SCHEMA

    text = (repo_data.ROOT / "docs" / "CLI.md").read_text().split("## Project settings", 1)[1]
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith("`"):
            rows[cells[0].strip("`")] = cells[1].strip("`")
    assert set(rows) == set(SCHEMA) == set(DEFAULT_SETTINGS)
    for key, default in DEFAULT_SETTINGS.items():
        assert rows[key] == (json.dumps(default) if not isinstance(default, str) else default), key


def test_version_0_manifest_without_names_is_a_clear_error(demo_copy):
    _write_manifest(demo_copy, {"version": 0, "subjects": [{"role": "source", "clips": []}]})
    with pytest.raises(FileFormatError, match="version-0 manifest.*lacks 'name'"):
        Project.open(demo_copy)


# ----------------------------------------------------------------------------- paths inside
def test_path_methods_refuse_names_and_symlinks_outside(demo_copy, tmp_path):
    p = Project.open(demo_copy)
    for call in (
        lambda: p.track_path("s1", "../../../outside/victim"),
        lambda: p.track_path("../x", "pripzn"),
        lambda: p.annotation_path("s1", "/abs", 3),
        lambda: p.model_path("../../outside/evilsubj"),
        lambda: p.mapping_path("../sparse"),
        lambda: p.reference_path("s1", "a\x00b"),
        lambda: p.export_path("../x.mp4"),
    ):
        with pytest.raises(ProjectError):
            call()
    outside = tmp_path / "outside"
    outside.mkdir()
    (demo_copy / "tracks").symlink_to(outside, target_is_directory=True)
    with pytest.raises(UnsafePathError, match="outside the project"):
        p.track_path("s1", "pripzn")
    (demo_copy / "exports").symlink_to(outside, target_is_directory=True)
    with pytest.raises(UnsafePathError):
        p.export_path("x.mp4")
    # an annotation folder swapped for a link outside: no read, no write there
    ann = demo_copy / "annotations" / "s1" / "pripzn"
    shutil.rmtree(ann)
    ann.symlink_to(outside, target_is_directory=True)
    with pytest.raises(UnsafePathError):
        p.set_annotation("s1", "pripzn", 3, repo_data.reference("s1", "pripzn")[3])
    assert list(outside.iterdir()) == []


def test_clip_files_may_point_outside_only_when_linked(demo_copy, tmp_path):
    victim = tmp_path / "victim.mpg"
    shutil.copyfile(repo_data.clip_path("s1", "pripzn"), victim)
    data = _manifest(demo_copy)
    data["subjects"]["s1"]["clips"]["pripzn"]["link"] = False
    _write_manifest(demo_copy, data)
    # demo_copy links every video outside: a clip recorded as not linked is refused
    with pytest.raises(UnsafePathError, match="not recorded as linked"):
        Project.open(demo_copy).clip_path("s1", "pripzn")
    data["subjects"]["s1"]["clips"]["pripzn"]["link"] = True
    _write_manifest(demo_copy, data)
    assert Project.open(demo_copy).clip_path("s1", "pripzn") == demo_copy / "clips/s1/pripzn.mpg"
    # a manifest from before links were recorded: the symlinks --link made are links
    p = Project.open(demo_copy)
    assert p.clip("s1", "swwv9a").link is True
    p.save()
    assert _manifest(demo_copy)["subjects"]["s1"]["clips"]["swwv9a"]["link"] is True
    # a linked clip's target is protected from outputs
    with pytest.raises(ProjectError, match="which the project reads"):
        p.check_output_path(Path(os.path.realpath(demo_copy / "clips/s1/pripzn.mpg")))
    with pytest.raises(ProjectError, match="which the project reads"):
        p.check_output_path(demo_copy / "annotations" / "s1" / "x.pts")
    assert p.check_output_path(tmp_path / "out.mp4") == tmp_path / "out.mp4"


_NAMES = st.one_of(
    st.sampled_from(["s1", "s23", "pripzn", "ok.name", "a-b_c", "..", ".", "../x", "../../outside/victim",
                     "/etc/passwd", "/tmp", "a/b", "a\\b", "a\x00b", "x" * 300, "x" * MAX_NAME, "ü", "CON",
                     "", " ", "a..b", "...", "~", "$HOME", "link_out"]),
    st.text(min_size=0, max_size=12),
)
_FILES = st.one_of(
    st.sampled_from(["clips/s1/pripzn.mpg", "clips/s1/link_out.mpg", "../../../etc/passwd", "/etc/passwd",
                     "clips/../../x", "clips/s1/", "clips/s1/./x.mpg", "link_dir/x.mpg", "x" * 2000, "a\x00b"]),
    st.text(min_size=0, max_size=20),
    st.integers(), st.none(),
)


@st.composite
def _manifests(draw):
    subjects = {}
    for role in ("source", "target"):
        clips = {}
        for _ in range(draw(st.integers(0, 3))):
            clips[draw(_NAMES)] = {
                "file": draw(_FILES), "n_frames": draw(st.sampled_from([75, 0, -1, 10**9, "x"])),
                "fps": 25.0, "width": 360, "height": 288, "has_audio": True,
                **({"link": draw(st.sampled_from([True, False, "yes"]))} if draw(st.booleans()) else {}),
            }
        ref = draw(st.sampled_from([None, {"clip": next(iter(clips), "x"), "index": 3}, "junk"]))
        subjects[draw(_NAMES)] = {"role": role, "clips": clips, "reference_frame": ref}
    settings_block = draw(st.sampled_from([{}, None, "garbage", {"n_scales": "abc"}, {"top_k": 3}]))
    return {"schema_version": draw(st.sampled_from([1, 0, "1"])), "name": "p", "subjects": subjects,
            "settings": settings_block}


def _every_path(p: Project):
    """Every path the path methods give over every subject and clip (refusals skipped)."""
    calls = [lambda: p.root / "project.json", p.ssim_path, p.pairs_path, lambda: p.exports_dir,
             lambda: p.mapping_path("sparse")]
    for s in p.subjects:
        calls.append(lambda s=s: p.model_path(s))
        for c in p.subjects[s].clips:
            linked = bool(p.clip(s, c).link)
            calls += [
                (lambda s=s, c=c: p.clip_path(s, c).parent) if linked else (lambda s=s, c=c: p.clip_path(s, c)),
                lambda s=s, c=c: p.track_path(s, c),
                lambda s=s, c=c: p.reference_path(s, c),
                lambda s=s, c=c: p.annotation_path(s, c, 0),
                lambda s=s, c=c: p._annotation_dir(s, c),
            ]
    for call in calls:
        try:
            yield call()
        except AamError:
            continue


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(manifest=_manifests(), extra=_NAMES)
def test_property_generated_manifests_open_clean_or_fail_clearly(manifest, extra):
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        root = base / "proj"
        outside = base / "outside"
        (root / "clips" / "s1").mkdir(parents=True)
        outside.mkdir()
        (outside / "victim.mpg").write_bytes(b"x")
        (root / "clips" / "s1" / "link_out.mpg").symlink_to(outside / "victim.mpg")
        (root / "link_dir").symlink_to(outside, target_is_directory=True)
        (root / "project.json").write_text(json.dumps(manifest))
        try:
            p = Project.open(root)
        except AamError:
            return
        for path in _every_path(p):
            assert _inside(root, path), path
        # names from the outside world (CLI options) given to every path method
        for call in (lambda: p.track_path(extra, extra), lambda: p.model_path(extra),
                     lambda: p.mapping_path(extra), lambda: p.annotation_path(extra, extra, 1),
                     lambda: p.reference_path(extra, extra), lambda: p.export_path(extra)):
            try:
                path = call()
            except AamError:
                continue
            assert _inside(root, path), path
        p.save()  # a project that opens saves, and opens again the same
        assert Project.open(root).to_json() == p.to_json()
        assert sorted(os.listdir(outside)) == ["victim.mpg"]


def test_name_rule():
    assert is_valid_name("s1") and is_valid_name("a.b-c_d") and is_valid_name("x" * MAX_NAME)
    for bad in ("", ".", "..", "../a", "a/b", "/a", "-a", "_a", "a\x00", "é", "x" * (MAX_NAME + 1), None, 3):
        assert not is_valid_name(bad)


# ----------------------------------------------------------------------------- lock
_HOLDER = r"""
import sys, time
from aamcore.project.project import Project
p = Project.open(sys.argv[1])
with p.writing("run"):
    print("locked", flush=True)
    time.sleep(float(sys.argv[2]))
print("released", flush=True)
"""


def test_second_writer_waits_then_names_the_holder(demo_copy):
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(demo_copy), "30"], stdout=subprocess.PIPE,
                            text=True, env=_env())
    try:
        assert proc.stdout.readline().strip() == "locked"
        p = Project.open(demo_copy)
        t0 = time.monotonic()
        with pytest.raises(ProjectBusyError, match=rf"project in use by PID {proc.pid} \(run\)"):
            with p.writing("import-landmarks", timeout=0.6):
                pass
        assert time.monotonic() - t0 >= 0.5
        with pytest.raises(ProjectBusyError, match=r"\(run\)"):
            with p.writing("annotate", timeout=0):
                pass
    finally:
        proc.kill()
        proc.wait()
    # the holder died: the lock went with it
    with Project.open(demo_copy).writing("x", timeout=1):
        pass


def test_waiting_writer_gets_the_lock_when_released(demo_copy):
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(demo_copy), "0.8"], stdout=subprocess.PIPE,
                            text=True, env=_env())
    try:
        assert proc.stdout.readline().strip() == "locked"
        p = Project.open(demo_copy)
        p.set_reference_frame("s1", ("pripzn", 3))  # waits (default 5 s), then writes
        assert Project.open(demo_copy).reference_frame("s1") == ("pripzn", 3)
    finally:
        proc.wait(timeout=10)


def test_lock_is_reentrant_in_a_thread_exclusive_across_threads(demo_copy):
    import threading

    p = Project.open(demo_copy)
    errors = []
    with p.writing("outer"), p.writing("inner"):
        p.save()  # takes it again: no self-deadlock

        def other():
            try:
                with Project.open(demo_copy).writing("thread", timeout=0.2):
                    pass
            except ProjectBusyError as e:
                errors.append(e)

        t = threading.Thread(target=other)
        t.start()
        t.join()
    assert len(errors) == 1
    with p.writing("after", timeout=0):
        pass


def test_background_work_leaves_the_write_lock_free_and_stops_the_sweep(demo_copy):
    """A batch (``Project.working``) runs for minutes beside the editor: the editor's saves
    do not wait for it, and no ``Project.open`` deletes a video a job is writing."""
    import threading

    p = Project.open(demo_copy)
    (demo_copy / "exports").mkdir(exist_ok=True)
    writing = demo_copy / "exports" / ".a.mp4.k2j3h4.aamtmp"
    writing.write_text("a job's video, half-way")
    busy = []
    with p.working("batch"):
        def editor():  # another thread: as another process would
            with Project.open(demo_copy).writing("annotate", timeout=0):
                busy.append(writing.exists())
            try:
                with Project.open(demo_copy).working("batch", timeout=0.2):
                    pass
            except ProjectBusyError as e:
                busy.append(str(e))

        t = threading.Thread(target=editor)
        t.start()
        t.join()
    assert busy[0] is True and "another batch is running" in busy[1]
    Project.open(demo_copy)  # nobody at work any more: a killed job's file goes
    assert not writing.exists()


_ADDER = r"""
import sys
from pathlib import Path
from aamcore.project.project import Project
root, videos = sys.argv[1], sys.argv[2:]
for v in videos:
    Project.open(root).add_clips("s1", [v], link=True)
print("done", flush=True)
"""

_REFERENCER = r"""
import sys
from aamcore.project.project import Project
root, n = sys.argv[1], int(sys.argv[2])
stale = Project.open(root)          # opened once, like the GUI: never re-opened
for k in range(n):
    stale.set_reference_frame("s23", ("priazn", k % 75))
    stale.settings["top_k"] = 1 + k % 9
    stale.save()
print("done", flush=True)
"""


def test_two_writers_at_once_lose_no_update(demo_copy, tmp_path):
    src = repo_data.clip_path("s1", "pripzn")
    videos = []
    for k in range(8):
        v = tmp_path / "videos" / f"new{k}.mpg"
        v.parent.mkdir(exist_ok=True)
        v.symlink_to(src)
        videos.append(str(v))
    procs = [
        subprocess.Popen([sys.executable, "-c", _ADDER, str(demo_copy), *videos[:4]], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=_env()),
        subprocess.Popen([sys.executable, "-c", _ADDER, str(demo_copy), *videos[4:]], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=_env()),
        subprocess.Popen([sys.executable, "-c", _REFERENCER, str(demo_copy), "30"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=_env()),
    ]
    for proc in procs:
        out, err = proc.communicate(timeout=180)
        assert proc.returncode == 0, err
    p = Project.open(demo_copy)
    assert {f"new{k}" for k in range(8)} <= set(p.clip_names("s1"))
    assert set(repo_data.DEMO_CLIPS["s1"]) <= set(p.clip_names("s1"))
    assert p.reference_frame("s23") == ("priazn", 29)
    assert p.settings["top_k"] == 1 + 29 % 9


def test_stale_in_memory_project_keeps_what_another_wrote(demo_copy, tmp_path):
    gui = Project.open(demo_copy)  # open in the GUI
    v = tmp_path / "extra.mpg"
    v.symlink_to(repo_data.clip_path("s1", "pripzn"))
    Project.open(demo_copy).add_clips("s1", [v], link=True)  # the CLI adds a clip
    gui.set_reference_frame("s1", ("pripzn", 4))  # the GUI sets a reference
    gui.settings["top_k"] = 7
    gui.save()
    p = Project.open(demo_copy)
    assert "extra" in p.clip_names("s1") and p.reference_frame("s1") == ("pripzn", 4)
    assert p.settings["top_k"] == 7 and "extra" in gui.clip_names("s1")
    # refresh() takes in another process's change without saving
    other = Project.open(demo_copy)
    other.set_reference_frame("s23", ("priazn", 9))
    assert gui.refresh() and gui.reference_frame("s23") == ("priazn", 9)


# ----------------------------------------------------------------------------- checksums
@pytest.fixture()
def small_project(tmp_path):
    clip = repo_data.clip_path
    return Project.create(tmp_path / "p", source=("s1", [clip("s1", "pripzn"), clip("s1", "bbaf2n")]),
                          target=("s23", [clip("s23", "priazn")]))


def test_clip_checksum_recorded_and_changes_invalidate_outputs(small_project):
    import hashlib

    p = small_project
    want = hashlib.sha256(repo_data.clip_path("s1", "pripzn").read_bytes()).hexdigest()
    assert p.clip_checksum("s1", "pripzn") == want
    assert _manifest(p.root)["subjects"]["s1"]["clips"]["pripzn"]["sha256"] == want
    assert p.check_clip("s1", "pripzn") and p.stale_outputs("s1", "pripzn") == []
    p.set_annotation("s1", "pripzn", 5, repo_data.reference("s1", "pripzn")[5])
    for path in (p.track_path("s1", "pripzn"), p.track_path("s1", "bbaf2n"), p.model_path("s1"),
                 p.track_path("s23", "priazn"), p.mapping_path("sparse"), p.export_path("pripzn_sparse.mp4"),
                 p.export_path("bbaf2n_sparse.mp4")):
        atomic_write_text(path, "x")
    # the video is replaced by another one
    video = p.clip_path("s1", "pripzn")
    shutil.copyfile(repo_data.clip_path("s1", "swwv9a"), video)
    assert not Project.open(p.root).check_clip("s1", "pripzn")
    stale = {q.relative_to(p.root).as_posix() for q in Project.open(p.root).stale_outputs("s1", "pripzn")}
    assert stale == {"tracks/s1/pripzn.npz", "tracks/s1/bbaf2n.npz", "models/s1.aam.npz", "mappings/sparse.npz",
                     "exports/pripzn_sparse.mp4", "exports/bbaf2n_sparse.mp4"}
    # an unseen clip changes: its own track and exports only
    assert {q.name for q in p.outputs_of("s1", "bbaf2n")} == {"bbaf2n.npz", "bbaf2n_sparse.mp4"}
    removed = Project.open(p.root).invalidate_clip("s1", "pripzn")
    assert {q.relative_to(p.root).as_posix() for q in removed} == stale
    again = Project.open(p.root)
    assert again.check_clip("s1", "pripzn") and again.annotated_indices("s1", "pripzn") == [5]
    assert (p.root / "tracks/s23/priazn.npz").exists()


def test_a_clip_changed_after_a_check_in_the_same_process_is_still_stale(small_project):
    # stale_inputs skips a clip whose checksum this process already computed for the
    # file's current state; a change after that check must still be caught.
    from aamcore.project.project import StaleClipError

    p = small_project
    p.set_annotation("s1", "pripzn", 5, repo_data.reference("s1", "pripzn")[5])
    track = p.track_path("s1", "bbaf2n")
    atomic_write_text(track, "x")
    p.require_fresh([track])  # hashes the clips the track depends on
    p.require_fresh([track])  # the same files: skipped as known
    video = p.clip_path("s1", "pripzn")  # the training clip of the model the track was fitted with
    with open(video, "ab") as f:
        f.write(b"\0" * 16)
    with pytest.raises(StaleClipError, match="s1/pripzn"):
        p.require_fresh([track])
    assert list(p.stale_inputs([track])) == [("s1", "pripzn")]


def test_old_manifest_gets_checksums_lazily(demo_copy):
    data = _manifest(demo_copy)
    for s in data["subjects"].values():
        for c in s["clips"].values():
            c.pop("sha256", None)
    _write_manifest(demo_copy, data)
    p = Project.open(demo_copy)
    assert p.clip_checksum("s1", "pripzn") is None
    assert p.check_clip("s1", "pripzn")
    assert len(_manifest(demo_copy)["subjects"]["s1"]["clips"]["pripzn"]["sha256"]) == 64


# ----------------------------------------------------------------------------- clean-up, permissions
def test_stale_temporary_files_are_removed_on_open(demo_copy, tmp_path):
    (demo_copy / "exports").mkdir()
    stale = [demo_copy / "exports" / ".a.mp4.k2j3h4.aamtmp", demo_copy / ".project.json.abcd1234.tmp",
             demo_copy / "clips" / "s1" / ".x.mpg.tmp", demo_copy / "annotations" / "s1" / ".00003.pts.q1w2e3.aamtmp"]
    for f in stale:
        f.write_text("partial")
    keep = [demo_copy / "exports" / "a.mp4", demo_copy / "exports" / "notes.tmp"]
    for f in keep:
        f.write_text("mine")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / ".b.npz.zzzzzz.aamtmp").write_text("not ours")
    (demo_copy / "linked").symlink_to(outside, target_is_directory=True)
    (demo_copy / ".c.aamtmp").symlink_to(outside / ".b.npz.zzzzzz.aamtmp")
    # while another writer is at work, nothing is removed (it may be its file)
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(demo_copy), "30"], stdout=subprocess.PIPE,
                            text=True, env=_env())
    try:
        assert proc.stdout.readline().strip() == "locked"
        for f in stale:
            f.write_text("partial")
        Project.open(demo_copy)
        assert all(f.exists() for f in stale)
    finally:
        proc.kill()
        proc.wait()
    Project.open(demo_copy)
    assert not any(f.exists() for f in stale)
    assert all(f.exists() for f in keep)
    assert (outside / ".b.npz.zzzzzz.aamtmp").exists() and os.path.islink(demo_copy / ".c.aamtmp")


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_atomic_writes_respect_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        atomic_save_npz(tmp_path / "b.npz", a=np.zeros(3))
        with open(tmp_path / "plain.txt", "w") as f:
            f.write("x")
    finally:
        os.umask(old)
    plain = stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode)
    assert plain == 0o666 & ~umask
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == plain
    assert stat.S_IMODE((tmp_path / "b.npz").stat().st_mode) == plain


def test_atomic_write_keeps_an_existing_files_mode(tmp_path):
    f = tmp_path / "shared.json"
    f.write_text("{}")
    f.chmod(0o664)
    atomic_write_text(f, "{\"a\": 1}")
    assert stat.S_IMODE(f.stat().st_mode) == 0o664



def test_atomic_copy_streams_the_whole_file_and_leaves_no_temporary(tmp_path):
    src = tmp_path / "clip.mpg"
    data = os.urandom(3 * 1000 + 7)
    src.write_bytes(data)
    dest = tmp_path / "clips" / "clip.mpg"
    assert atomic_copy(src, dest, chunk=1000) == dest          # several chunks, folder created
    assert dest.read_bytes() == data
    assert sorted(p.name for p in dest.parent.iterdir()) == ["clip.mpg"]


def test_a_copy_that_fails_half_way_keeps_the_old_file(tmp_path, monkeypatch):
    src, dest = tmp_path / "new.mpg", tmp_path / "clip.mpg"
    src.write_bytes(b"new content")
    dest.write_bytes(b"old")

    def half_then_fail(fsrc, fdst, length=0):
        fdst.write(fsrc.read(3))
        raise OSError("disk full")

    monkeypatch.setattr(shutil, "copyfileobj", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        atomic_copy(src, dest)
    assert dest.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mpg", "new.mpg"]


# ----------------------------------------------------------------------------- safe .npz
def _npz_with_member(path: Path, name: str, raw: bytes, *, file_size: int | None = None):
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(zipfile.ZipInfo(name), raw)
    if file_size is not None:  # patch the declared size in both headers
        data = bytearray(path.read_bytes())
        real = len(raw).to_bytes(4, "little")
        new = file_size.to_bytes(4, "little")
        data = data.replace(real + real, real + new)  # crc, compressed, uncompressed
        path.write_bytes(bytes(data))


def _npy(arr, header_shape=None) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=True)
    raw = buf.getvalue()
    if header_shape is not None:
        raw = raw.replace(repr(arr.shape).encode(), repr(header_shape).encode(), 1)
    return raw


def test_npz_object_member_is_refused(tmp_path):
    f = tmp_path / "track.npz"
    _npz_with_member(f, "points.npy", _npy(np.array([{"evil": 1}], dtype=object)))
    with pytest.raises(NpzFormatError, match=r"track.npz: member 'points': holds Python objects"):
        read_npz(f)


def test_npz_header_claiming_terabytes_is_refused_before_allocating(tmp_path):
    f = tmp_path / "big.npz"
    n = 7 * 2**40 // 8
    arr = np.zeros(10)
    _npz_with_member(f, "points.npy", _npy(arr, header_shape=(n,)))
    with pytest.raises(NpzFormatError, match=r"member 'points': header claims shape \(962072674304,\)"):
        read_npz(f)
    g = tmp_path / "declared.npz"
    _npz_with_member(g, "points.npy", _npy(arr), file_size=3 * 2**30)
    with pytest.raises(NpzFormatError, match=r"member 'points': declares 3.0 GiB"):
        read_npz(g)


def test_npz_spec_checks_shape_dtype_finiteness(tmp_path):
    f = tmp_path / "m.npz"
    spec = {"points": Member("f", ("n", 68, 2)), "w": Member("f", (None,), finite=True),
            "lost": Member("b", ("n",)), "opt": Member("f", required=False)}
    good = dict(points=np.zeros((4, 68, 2)), w=np.ones(3), lost=np.zeros(4, bool))
    f.write_bytes(npz_bytes(**good))
    out = read_npz(f, spec, sizes={"n": 4})
    assert out["points"].shape == (4, 68, 2) and out["lost"].dtype == bool
    for change, match in [
        (dict(points=np.zeros((4, 2, 68))), r"'points': has shape \(4, 2, 68\), expected \(4, 68, 2\)"),
        (dict(points=np.zeros((5, 68, 2))), r"'points': has shape \(5, 68, 2\), expected \(4, 68, 2\)"),
        (dict(w=np.array([1.0, np.nan])), r"'w': holds 1 non-finite values"),
        (dict(w=np.array(["a"])), r"'w': has dtype <U1, expected float"),
        (dict(lost=np.zeros(3, bool)), r"'lost': has shape \(3,\), expected \(4,\)"),
    ]:
        f.write_bytes(npz_bytes(**{**good, **change}))
        with pytest.raises(NpzFormatError, match=match):
            read_npz(f, spec, sizes={"n": 4})
    f.write_bytes(npz_bytes(points=good["points"], lost=good["lost"]))
    with pytest.raises(NpzFormatError, match="member 'w': missing"):
        read_npz(f, spec)
    f.write_bytes(npz_bytes(**good, junk=np.zeros(1)))
    with pytest.raises(NpzFormatError, match="member 'junk': unexpected"):
        read_npz(f, spec, allow_extra=False)


def test_npz_not_a_zip_and_odd_members(tmp_path):
    f = tmp_path / "x.npz"
    f.write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(NpzFormatError, match="x.npz: not an .npz archive"):
        read_npz(f)
    with pytest.raises(NpzFormatError, match="no such file"):
        read_npz(tmp_path / "missing.npz")
    with pytest.raises(NpzFormatError, match="is a folder"):
        read_npz(tmp_path)
    _npz_with_member(f, "../evil.npy", _npy(np.zeros(2)))
    with pytest.raises(NpzFormatError, match="not an array member"):
        read_npz(f)
    with zipfile.ZipFile(f, "w") as zf:
        zf.writestr("a.npy", _npy(np.zeros(2)))
        with pytest.warns(UserWarning):
            zf.writestr("a.npy", _npy(np.zeros(3)))
    with pytest.raises(NpzFormatError, match="'a': appears twice"):
        read_npz(f)
    _npz_with_member(f, "a.npy", b"\x93NUMPY garbage")
    with pytest.raises(NpzFormatError, match="'a': not a readable array"):
        read_npz(f)


def test_reference_landmarks_read_safely(demo_copy):
    p = Project.open(demo_copy)
    assert p.reference_landmarks("s1", "pripzn").shape == (75, 68, 2)
    ref = p.reference_path("s1", "pripzn")
    ref.unlink()
    ref.write_bytes(npz_bytes(points=np.zeros((74, 68, 2))))
    with pytest.raises(FileFormatError, match=r"pripzn.npz: member 'points': has shape \(74, 68, 2\)"):
        p.reference_landmarks("s1", "pripzn")
    _npz_with_member(ref, "points.npy", _npy(np.array([None], dtype=object)))
    with pytest.raises(FileFormatError, match="holds Python objects"):
        p.reference_landmarks("s1", "pripzn")


# ----------------------------------------------------------------------------- annotations read checked
def test_annotation_past_the_last_frame_and_far_outside_are_clear(demo_copy):
    p = Project.open(demo_copy)
    folder = p._annotation_dir("s1", "pripzn")
    first = sorted(folder.glob("*.pts"))[0]
    shutil.copyfile(first, folder / "00080.pts")
    with pytest.raises(FileFormatError, match=r"00080.pts: annotation of frame 80, past the last frame"):
        p.annotated_indices("s1", "pripzn")
    (folder / "00080.pts").unlink()
    text = first.read_text().splitlines()
    i = next(k for k, line in enumerate(text) if line[:1].isdigit() and " " in line)
    text[i] = "900100 20"
    first.write_text("\n".join(text) + "\n")
    with pytest.raises(FileFormatError, match=first.name):
        p.annotation("s1", "pripzn", int(first.stem))
