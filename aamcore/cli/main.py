"""The ``aamcore`` command line (the contract is ``shared/design/CLI.md``).

This module is the parser and the dispatch table (:data:`COMMANDS`); each
command is a function of :mod:`aamcore.cli.commands`, which calls the steps
(:mod:`aamcore.steps`) and reports.  User errors (:class:`aamcore.errors.AamError`) print one
line on stderr and exit 2, with nothing changed on disk; progress goes to
stderr; ``--json`` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import sys
from pathlib import Path

import numpy as np

from aamcore import __version__
from aamcore.cli import batch, commands
from aamcore.cli.argtypes import bounded_int, finite_float, positive_int
from aamcore.errors import AamError
from aamcore.project import lock
from aamcore.project.project import MANIFEST

EXIT_USER_ERROR = 2


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, like every other error."""

    def error(self, message):  # argparse API
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        sys.exit(EXIT_USER_ERROR)


# The numeric option types (kept under these names for callers of this module).
_positive_int = positive_int
_finite_float = finite_float


#: Every command and the function that runs it (:mod:`aamcore.cli.commands`).
COMMANDS = {
    "init": commands.cli_init,
    "add-clip": commands.cli_add_clip,
    "import-landmarks": commands.cli_import_landmarks,
    "export-landmarks": commands.cli_export_landmarks,
    "suggest-frames": commands.cli_suggest_frames,
    "build": commands.cli_build,
    "track": commands.cli_track,
    "reference": commands.cli_reference,
    "candidates": commands.cli_candidates,
    "accept": commands.cli_accept,
    "train": commands.cli_train,
    "evaluate": commands.cli_evaluate,
    "transfer": commands.cli_transfer,
    "run": commands.cli_run,
    "invalidate": commands.cli_invalidate,
    "batch": batch.cli_batch_command,
}

#: Commands that run without the project's write lock: ``init`` (a new project locks
#: itself), ``export-landmarks``, ``suggest-frames`` and ``evaluate`` (they only read, so
#: they also work on a read-only project; every write is an atomic rename, so what they
#: read is never half-written), and ``batch``, which
#: holds the project's work lock instead (``Project.working``, taken by ``run_batch``):
#: minutes of background transfers must not make the editor's saves and the other
#: commands wait, and the work lock still keeps the workers' ``Project.open`` from
#: sweeping the temporary files they are writing.  Every other command holds the write
#: lock for its whole run (``docs/RELIABILITY.md``); for ``track --workers`` that also
#: stops the sweep.
NO_WRITE_LOCK = frozenset({"init", "export-landmarks", "suggest-frames", "evaluate", "batch"})


# ---------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    p = _Parser(prog="aamcore", description="Facial performance transfer with Active Appearance Models.")
    p.add_argument("--version", action="version", version=f"aamcore {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    def add(name, help):
        sp = sub.add_parser(name, help=help, description=help)
        sp.add_argument("project", metavar="PROJECT", help="project folder")
        sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        sp.set_defaults(func=COMMANDS[name])
        return sp

    sp = add("init", "make a new project folder from video clips")
    sp.add_argument("--source", nargs="+", required=True, metavar=("NAME", "CLIP"), help="source subject and clips")
    sp.add_argument("--target", nargs="+", required=True, metavar=("NAME", "CLIP"), help="target subject and clips")
    sp.add_argument("--link", action="store_true", help="symlink the clips instead of copying them")

    sp = add("add-clip", "add clips to a subject")
    sp.add_argument("--subject", required=True)
    sp.add_argument("clips", nargs="+", metavar="CLIP")
    sp.add_argument("--link", action="store_true", help="symlink the clips instead of copying them")

    sp = add("import-landmarks", "import landmarks as annotations or reference")
    sp.add_argument("--subject", required=True)
    sp.add_argument("--clip", required=True)
    sp.add_argument("file", metavar="FILE", help=".pts, .ljson, dlib XML, CSV, COCO or landmark-track JSON "
                    "(CSV and COCO as export-landmarks writes them: this clip's rows by their frame numbers)")
    sp.add_argument("--frames", default=None, metavar="SPEC",
                    help="all, every:N, or a list like 0,12,40 (CSV, COCO: default the annotation rows, "
                         "or every row with --reference)")
    sp.add_argument("--reference", action="store_true", help="store as reference (evaluation only)")
    sp.add_argument("--ignore-checksum", action="store_true", help="accept a track JSON made for another video file")

    sp = add("export-landmarks", "export annotations and fitted tracks")
    sp.add_argument("--subject", required=True)
    sp.add_argument("--format", required=True, choices=["pts", "ljson", "coco", "csv"])
    sp.add_argument("out", metavar="OUT", help="output file (coco, csv) or folder (pts, ljson)")
    sp.add_argument("--overwrite", action="store_true", help="replace an existing OUT (or write into a full folder)")
    sp.add_argument("--worst", type=_positive_int, metavar="N",
                    help="only the N tracked frames to check first (lost, then by fit score)")

    sp = add("suggest-frames", "diverse frames of a subject to annotate next")
    sp.add_argument("--subject", required=True)
    sp.add_argument("-n", type=_positive_int, default=8, help="frames to suggest (>= 1)")
    sp.add_argument("--method", choices=["kmeans", "fps"], default="kmeans",
                    help="k-means medoids or farthest-point sampling of face-crop features")
    sp.add_argument("--seed", type=bounded_int(0), default=0, help="k-means seed (same seed, same frames)")

    sp = add("build", "build each subject's AAM from its annotations")
    sp.add_argument("--subject")
    sp.add_argument("--features", choices=["grey", "igo"], default=None,
                    help="what the fitters run on: grey pixels or image gradient orientations")

    sp = add("track", "fit every frame of the clips")
    sp.add_argument("--subject")
    sp.add_argument("--clip")
    sp.add_argument("--algorithm", choices=["sic", "fast"], default=None)
    sp.add_argument("--motion", choices=["flow", "velocity"], default=None,
                    help="start prediction from the previous frame (default: optical flow)")

    sp = add("reference", "set or suggest a subject's reference frame")
    sp.add_argument("--subject", required=True)
    sp.add_argument("--frame", metavar="CLIP:INDEX")

    sp = add("candidates", "SSIM-ranked candidate target frames")
    sp.add_argument("--delta", type=_finite_float, help="SSIM threshold (a finite number)")
    sp.add_argument("--top", type=_positive_int, default=5, help="candidates per source frame (>= 1)")

    sp = add("accept", "accept correspondence pairs")
    g = sp.add_mutually_exclusive_group(required=True)
    g.add_argument("--pair", nargs="+", metavar="SRC_CLIP:I=TGT_CLIP:J")
    g.add_argument("--auto", action="store_true")
    sp.add_argument("--max", type=_positive_int, default=100, help="automatic pairs at most (>= 1)")

    sp = add("train", "learn the mappings W_u, W_l, W_t")
    sp.add_argument("--method", default="all", choices=["theobald", "ridge", "sparse", "gp", "all"])

    sp = add("evaluate", "the measures of METHOD.md section 7")
    sp.add_argument("--plots", metavar="DIR", help="also write PNG figures to DIR")

    sp = add("transfer", "transfer a source clip onto the target")
    sp.add_argument("--clip", required=True)
    sp.add_argument("--onto", metavar="TARGET_CLIP[:INDEX]")
    sp.add_argument("--method", default=None)
    sp.add_argument("--layout", choices=["target", "side-by-side"], default="target")
    sp.add_argument("--landmarks", action="store_true", help="overlay the transferred landmarks")
    sp.add_argument("--eye-opening", choices=["mapped", "geometric"], default=None,
                    help="the result's eyes as the maps give them, or opening and closing as the source's "
                         "('geometric': blinks the pairs do not carry); default: the project's eye_opening setting")
    sp.add_argument("--out", required=True, metavar="FILE.mp4")
    sp.add_argument("--overwrite", action="store_true", help="replace FILE.mp4 if it exists")
    sp.add_argument("--allow-lost", action="store_true",
                    help="transfer even when most frames of the source clip or of the scene are lost")

    add("run", "every step with defaults, end to end")

    sp = add("invalidate", "accept a clip's changed video: remove the tracks, models and exports made from the old one")
    sp.add_argument("--subject", required=True)
    sp.add_argument("--clip", required=True)

    batch.add_executor_arguments(sub.choices["track"])
    batch.add_batch_arguments(add("batch", "many transfers as jobs on Dask (resumable, fault-tolerant)"))
    return p


def main(argv=None) -> int:
    """Entry point of the ``aamcore`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command in NO_WRITE_LOCK or not (Path(args.project) / MANIFEST).is_file():
            result = args.func(args)  # not a project: the command says so
        else:
            with lock.writing(args.project, args.command):
                result = args.func(args)
    except AamError as e:
        sys.stderr.write(f"aamcore {args.command}: error: {e}\n")
        return getattr(e, "exit_code", EXIT_USER_ERROR)  # batch: 1 when some jobs failed
    except OSError as e:
        # The environment said no (read-only project, disk full, a file missing or a folder
        # where a file should be, a dangling link): one line naming the path, no traceback.
        sys.stderr.write(f"aamcore {args.command}: error: {os_error_line(e, args.project)}\n")
        return EXIT_USER_ERROR
    except MemoryError:
        sys.stderr.write(f"aamcore {args.command}: error: {args.project}: out of memory (the input is too large "
                         "for this machine, or a setting asks for too much)\n")
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        sys.stderr.write(f"aamcore {args.command}: interrupted\n")
        return 130
    if args.json:
        # Strict JSON: NaN (e.g. the correlation of a constant signal) becomes null.
        print(json.dumps(_finite(result if result is not None else {}), default=_json_default, allow_nan=False))
    return 0


def console_main() -> int:
    """The ``aamcore`` console script (and ``python -m aamcore``): :func:`main`, then the
    process ends without the interpreter's teardown.

    Why: clearing ~500 modules (numpy, OpenCV, PyAV, ...) and collecting every object at
    exit cost 75-86 ms of each command (``aamcore transfer`` of a demo clip: 1.24 -> 1.10 s
    and 1.28 -> 1.19 s wall, medians of 10 paired runs), and start-up counts for every
    command and batch job (issue 17).  What a normal exit must still do is done: the
    ``atexit`` handlers run (Dask, multiprocessing, coverage), and stdout and stderr are
    flushed.  Every file the library writes is closed (and renamed into place) before
    :func:`main` returns.  When another thread is still running, or a flush fails (a
    closed pipe), the interpreter ends the normal way.
    """
    import atexit
    import os
    import threading

    code = main()
    if threading.active_count() > 1:
        return code
    try:
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    except BaseException:  # e.g. BrokenPipeError: let the normal exit report it
        return code
    os._exit(code)


def os_error_line(e: OSError, project) -> str:
    """One line for an ``OSError``: the path (the project's when the error names none),
    what the system said, and a hint for the usual causes.

    Parameters
    ----------
    e : OSError
        The error.
    project : str or Path
        The project folder of the command (named when ``e`` has no file name).
    """
    path = e.filename if e.filename is not None else project
    where = f"{path} -> {e.filename2}" if e.filename2 is not None else f"{path}"
    reason = e.strerror or type(e).__name__
    hint = _OS_HINTS.get(e.errno or 0, "")
    return f"{where}: {reason}{hint}"


_OS_HINTS = {
    errno.EROFS: " (the project is on a read-only file system; copy it somewhere writable)",
    errno.EACCES: " (no permission; check the owner and mode of the file and its folder)",
    errno.ENOSPC: " (the disk is full; free some space and run the command again)",
    errno.ENOTDIR: " (a file stands where a folder is expected)",
    errno.EISDIR: " (a folder stands where a file is expected)",
    errno.ENOENT: " (missing; for a linked clip, the file the link points to may be gone)",
}


def _finite(o):
    """``o`` with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
