"""No traceback when the environment says no (issue 15, item 1): a read-only project, a
full disk, a file where a folder should be, a missing file, a dangling ``--link``, and
running out of memory each give one line naming the path, and a non-zero exit.

The read-only file system and the full disk are real: the command runs in a private
mount namespace (``unshare -rm``) where the demo copy is bind-mounted read-only, or its
``models/`` folder is a 1 MiB tmpfs.  Out of memory is real too: an address-space limit
(``RLIMIT_AS``) on the process, and a manifest that claims a clip of 10^8 frames.
"""

from __future__ import annotations

import argparse
import json
import resource
import shlex
import shutil
import subprocess
import sys

import pytest

import repo_data
from aamcore.cli.main import build_parser
from aamcore.io.landmarks.pts import write_pts

AAMCORE = [sys.executable, "-m", "aamcore"]


def aamcore(*args, preexec_fn=None):
    return subprocess.run([*AAMCORE, *map(str, args)], capture_output=True, text=True, timeout=300,
                          preexec_fn=preexec_fn)


def one_line_error(r, *needles):
    """The run failed with exactly one line on stderr, holding every needle."""
    assert r.returncode != 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "[" not in ln]  # progress bars aside
    errors = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert "Traceback" not in r.stderr, r.stderr
    assert len(errors) == 1 and len(lines) == 1, r.stderr
    for n in needles:
        assert str(n) in errors[0], (n, r.stderr)
    return errors[0]


def _namespaces_work() -> bool:
    if shutil.which("unshare") is None:
        return False
    r = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt 2>/dev/null || "
                        "mount -t tmpfs -o size=64k tmpfs /tmp"], capture_output=True)
    return r.returncode == 0


needs_namespaces = pytest.mark.skipif(not _namespaces_work(), reason="no unprivileged mount namespaces here")


def in_namespace(setup: str, *args):
    """Run ``aamcore ARGS`` after the shell commands ``setup``, in a private mount namespace."""
    cmd = " ".join(shlex.quote(str(a)) for a in [*AAMCORE, *args])
    return subprocess.run(["unshare", "-rm", "sh", "-c", f"{setup} && exec {cmd}"], capture_output=True,
                          text=True, timeout=300)


@needs_namespaces
def test_read_only_project_is_one_line_and_export_still_works(demo_copy, tmp_path):
    q = shlex.quote(str(demo_copy))
    ro = f"mount --bind {q} {q} && mount -o remount,bind,ro {q}"
    pts = tmp_path / "f.pts"
    write_pts(pts, repo_data.reference("s1", "pripzn")[3])
    for args in (["build", demo_copy, "--subject", "s1"],
                 ["import-landmarks", demo_copy, "--subject", "s1", "--clip", "pripzn", pts, "--frames", "3"],
                 ["reference", demo_copy, "--subject", "s1", "--frame", "pripzn:3"],
                 ["add-clip", demo_copy, "--subject", "s1", repo_data.clip_path("s1", "bbaf2n")]):
        one_line_error(in_namespace(ro, *args), demo_copy, "Read-only file system")
    # Reading is still fine: export-landmarks takes no lock and writes outside.
    out = tmp_path / "out.csv"
    r = in_namespace(ro, "export-landmarks", demo_copy, "--subject", "s1", "--format", "csv", out)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 1000
    r = in_namespace(ro, "evaluate", demo_copy, "--json")  # reads only: no write lock either
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["subjects"]["s1"]["annotated_frames"] == 90


@needs_namespaces
def test_disk_full_while_saving_a_model_is_one_line_and_leaves_nothing(demo_copy):
    models = demo_copy / "models"
    models.mkdir()
    r = in_namespace(f"mount -t tmpfs -o size=1m tmpfs {shlex.quote(str(models))}", "build", demo_copy,
                     "--subject", "s1")
    one_line_error(r, models / "s1.aam.npz", "No space left on device", "disk is full")
    assert list(models.iterdir()) == []  # the tmpfs is gone; nothing was written through to the folder


def test_a_file_where_a_folder_should_be_is_one_line(demo_copy):
    (demo_copy / "models").write_text("not a folder")
    r = aamcore("build", demo_copy, "--subject", "s1")
    one_line_error(r, demo_copy / "models", "Not a directory")
    assert (demo_copy / "models").read_text() == "not a folder"


def test_dangling_link_is_one_line(tmp_path):
    video = tmp_path / "moved.mpg"
    shutil.copyfile(repo_data.clip_path("s1", "pripzn"), video)
    root = tmp_path / "p"
    r = aamcore("init", root, "--source", "s1", video, "--target", "s23", repo_data.clip_path("s23", "priazn"),
                "--link")
    assert r.returncode == 0, r.stderr
    marks = repo_data.write_track_json("s1", "pripzn", tmp_path / "m.json")
    video.unlink()  # the linked file is gone: the link in clips/s1/ dangles
    r = aamcore("import-landmarks", root, "--subject", "s1", "--clip", "moved", marks, "--frames", "every:5")
    one_line_error(r, root / "clips" / "s1" / "moved.mpg", "No such file", "link")
    assert not (root / "annotations").exists()


def _limit_memory():
    # 4 GB of address space: room for Python, numpy and OpenCV, not for 100 GiB.
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))


def test_out_of_memory_is_one_line(demo_copy, tmp_path):
    # A received project whose manifest claims 10^8 frames for a clip: storing one
    # frame's reference landmarks allocates (10^8, 68, 2) floats (101 GiB).
    data = json.loads((demo_copy / "project.json").read_text())
    data["subjects"]["s1"]["clips"]["pripzn"]["n_frames"] = 10**8
    (demo_copy / "project.json").write_text(json.dumps(data))
    (demo_copy / "reference" / "s1" / "pripzn.npz").unlink()
    pts = tmp_path / "f.pts"
    write_pts(pts, repo_data.reference("s1", "pripzn")[3])
    r = aamcore("import-landmarks", demo_copy, "--subject", "s1", "--clip", "pripzn", pts, "--frames", "3",
                "--reference", preexec_fn=_limit_memory)
    one_line_error(r, demo_copy, "out of memory")
    assert not (demo_copy / "reference" / "s1" / "pripzn.npz").exists()


def _options(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                for a in _options(sub):
                    yield (name, *a[1:]) if a[0] is None else a
        elif action.option_strings:
            yield None, action


def test_every_numeric_option_is_range_checked_by_the_parser():
    # A bare int or float type accepts 0, negatives, NaN: every numeric option uses a
    # checking type of aamcore.cli.argtypes instead.
    bare = [(cmd, a.option_strings[0]) for cmd, a in _options(build_parser()) if a.type in (int, float)]
    assert bare == []


@pytest.mark.parametrize("args, needle", [
    (["track", "{p}", "--workers", "0"], "--workers: 0 is below 1"),
    (["track", "{p}", "--workers", "100000"], "--workers: 100000 is above 256"),
    (["batch", "{p}", "--workers", "-1"], "--workers: -1 is below 1"),
    (["candidates", "{p}", "--top", "-3"], "--top: -3 is below 1"),
    (["candidates", "{p}", "--delta", "inf"], "--delta: inf is not finite"),
    (["accept", "{p}", "--auto", "--max", "1.5"], "--max: '1.5' is not a whole number"),
])
def test_numeric_options_out_of_range_are_one_line(demo_project, args, needle):
    r = aamcore(*[str(a).format(p=demo_project) for a in args])
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_os_error_line_names_the_path_and_the_cause(tmp_path):
    import errno

    from aamcore.cli.main import os_error_line

    proj = tmp_path / "p"
    model = proj / "models" / "s1.aam.npz"
    e = OSError(errno.EROFS, "Read-only file system", str(model))
    assert os_error_line(e, str(proj)) == (f"{model}: Read-only file system (the project is on a read-only "
                                           "file system; copy it somewhere writable)")
    assert os_error_line(OSError(errno.ENOSPC, "No space left on device"), proj).startswith(f"{proj}: No space")


@needs_namespaces
def test_a_change_the_full_disk_refuses_is_not_kept(tmp_path):
    # The Preview's "eyes" writes project.json at once: on a full disk the save fails, and the
    # project in memory must keep the old value, or the next save (of anything) would write
    # the setting the user was told had failed.
    folder = tmp_path / "p"
    folder.mkdir()
    code = (
        "import os\n"
        "from aamcore.project.project import Project\n"
        f"p = Project.open({str(folder)!r})\n"
        f"with open({str(folder / 'fill')!r}, 'wb') as f:\n"  # the lock file is made; then no room
        "    p.set_setting('default_method', 'ridge')\n"
        "    try:\n"
        "        f.write(b'x' * (1 << 20)); f.flush()\n"
        "    except OSError:\n"
        "        pass\n"
        "try:\n"
        "    p.set_setting('eye_opening', 'geometric')\n"
        "except OSError as e:\n"
        "    print('refused', e.errno)\n"
        "print('memory', p.settings['eye_opening'], p.settings['default_method'])\n"
        "ref = p.reference_frame('s1')\n"  # any change of the manifest: a reference frame too
        "try:\n"
        "    p.set_reference_frame('s1', ('pripzn', 7))\n"
        "except OSError as e:\n"
        "    print('refused', e.errno)\n"
        "print('reference kept', p.reference_frame('s1') == ref, ref != ('pripzn', 7))\n"
    )
    q = shlex.quote
    setup = (f"mount -t tmpfs -o size=64k tmpfs {q(str(folder))} && "
             f"cp {q(str(repo_data.DEMO / 'project.json'))} {q(str(folder))}/")
    r = subprocess.run(["unshare", "-rm", "sh", "-c", f"{setup} && exec {q(sys.executable)} -c {q(code)}"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "refused 28" in r.stdout, r.stdout  # ENOSPC
    assert "memory mapped ridge" in r.stdout, r.stdout
    assert r.stdout.count("refused 28") == 2 and "reference kept True True" in r.stdout, r.stdout
