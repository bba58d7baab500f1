"""The ``aamcore`` command line (the contract is ``shared/design/CLI.md``).

Each command parses its options, calls :mod:`aamcore.pipeline` or the project
API, and reports.  User errors (:class:`aamcore.errors.AamError`) print one
line on stderr and exit 2, with nothing changed on disk; progress goes to
stderr; ``--json`` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys

from .errors import AamError

EXIT_USER_ERROR = 2


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, like every other error."""

    def error(self, message):  # noqa: D401 - argparse API
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        sys.exit(EXIT_USER_ERROR)


def _progress(label):
    from .progress import ProgressBar

    return ProgressBar(label)


# ---------------------------------------------------------------------------- commands
def cmd_init(args):
    from .project import Project

    proj = Project.create(
        args.project,
        source=(args.source[0], args.source[1:]),
        target=(args.target[0], args.target[1:]),
        link=args.link,
        progress=_progress("probing clips"),
    )
    n = sum(len(s.clips) for s in proj.subjects.values())
    print(f"created project {proj.root} with {n} clips", file=sys.stderr)
    return {"project": str(proj.root), "subjects": {k: sorted(v.clips) for k, v in proj.subjects.items()}}


def cmd_add_clip(args):
    from .project import Project

    proj = Project.open(args.project)
    names = proj.add_clips(args.subject, args.clips, link=args.link, progress=_progress("probing clips"))
    return {"subject": args.subject, "added": names}


def cmd_import_landmarks(args):
    from .pipeline import import_landmarks
    from .project import Project

    proj = Project.open(args.project)
    frames = import_landmarks(
        proj,
        args.subject,
        args.clip,
        args.file,
        frames=args.frames,
        reference=args.reference,
        check_checksum=not args.ignore_checksum,
        progress=_progress("importing landmarks"),
    )
    kind = "reference landmarks" if args.reference else "annotations"
    print(f"imported {len(frames)} frames of {kind} into {args.subject}/{args.clip}", file=sys.stderr)
    return {"subject": args.subject, "clip": args.clip, "frames": frames, "reference": args.reference}


def cmd_export_landmarks(args):
    from .pipeline import export_landmarks
    from .project import Project

    proj = Project.open(args.project)
    counts = export_landmarks(proj, args.subject, args.format, args.out)
    print(
        f"exported {counts['annotation']} annotated and {counts['tracked']} tracked frames to {args.out}",
        file=sys.stderr,
    )
    return {"out": str(args.out), **counts}


def _pipeline_command(name):
    """A command implemented by the function of the same name in :mod:`aamcore.pipeline`."""

    def run(args):
        from . import pipeline
        from .project import Project

        project = Project.open(args.project)
        fn = getattr(pipeline, f"cli_{name.replace('-', '_')}", None)
        if fn is None:
            raise AamError(f"'{name}' is not available in this version of aamcore yet")
        return fn(project, args)

    return run


def _batch_command(args):
    from .batch import cli_batch
    from .project import Project

    return cli_batch(Project.open(args.project), args)


# ---------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    p = _Parser(prog="aamcore", description="Facial performance transfer with Active Appearance Models.")
    from . import __version__

    p.add_argument("--version", action="version", version=f"aamcore {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    def add(name, fn, help):
        sp = sub.add_parser(name, help=help, description=help)
        sp.add_argument("project", metavar="PROJECT", help="project folder")
        sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        sp.set_defaults(func=fn)
        return sp

    sp = add("init", cmd_init, "make a new project folder from video clips")
    sp.add_argument("--source", nargs="+", required=True, metavar=("NAME", "CLIP"), help="source subject and clips")
    sp.add_argument("--target", nargs="+", required=True, metavar=("NAME", "CLIP"), help="target subject and clips")
    sp.add_argument("--link", action="store_true", help="symlink the clips instead of copying them")

    sp = add("add-clip", cmd_add_clip, "add clips to a subject")
    sp.add_argument("--subject", required=True)
    sp.add_argument("clips", nargs="+", metavar="CLIP")
    sp.add_argument("--link", action="store_true", help="symlink the clips instead of copying them")

    sp = add("import-landmarks", cmd_import_landmarks, "import landmarks as annotations or reference")
    sp.add_argument("--subject", required=True)
    sp.add_argument("--clip", required=True)
    sp.add_argument("file", metavar="FILE", help=".pts, .ljson, dlib XML, CSV or landmark-track JSON")
    sp.add_argument("--frames", default=None, metavar="SPEC", help="all, every:N, or a list like 0,12,40")
    sp.add_argument("--reference", action="store_true", help="store as reference (evaluation only)")
    sp.add_argument("--ignore-checksum", action="store_true", help="accept a track JSON made for another video file")

    sp = add("export-landmarks", cmd_export_landmarks, "export annotations and fitted tracks")
    sp.add_argument("--subject", required=True)
    sp.add_argument("--format", required=True, choices=["pts", "ljson", "coco", "csv"])
    sp.add_argument("out", metavar="OUT", help="output file (coco, csv) or folder (pts, ljson)")

    sp = add("build", _pipeline_command("build"), "build each subject's AAM from its annotations")
    sp.add_argument("--subject")

    sp = add("track", _pipeline_command("track"), "fit every frame of the clips")
    sp.add_argument("--subject")
    sp.add_argument("--clip")
    sp.add_argument("--algorithm", choices=["sic", "fast"], default=None)

    sp = add("reference", _pipeline_command("reference"), "set or suggest a subject's reference frame")
    sp.add_argument("--subject", required=True)
    sp.add_argument("--frame", metavar="CLIP:INDEX")

    sp = add("candidates", _pipeline_command("candidates"), "SSIM-ranked candidate target frames")
    sp.add_argument("--delta", type=float)
    sp.add_argument("--top", type=int, default=5)

    sp = add("accept", _pipeline_command("accept"), "accept correspondence pairs")
    g = sp.add_mutually_exclusive_group(required=True)
    g.add_argument("--pair", nargs="+", metavar="SRC_CLIP:I=TGT_CLIP:J")
    g.add_argument("--auto", action="store_true")
    sp.add_argument("--max", type=int, default=100)

    sp = add("train", _pipeline_command("train"), "learn the mappings W_u, W_l, W_t")
    sp.add_argument("--method", default="all", choices=["theobald", "ridge", "sparse", "gp", "all"])

    sp = add("evaluate", _pipeline_command("evaluate"), "the measures of METHOD.md section 7")
    sp.add_argument("--plots", metavar="DIR", help="also write PNG figures to DIR")

    sp = add("transfer", _pipeline_command("transfer"), "transfer a source clip onto the target")
    sp.add_argument("--clip", required=True)
    sp.add_argument("--onto", metavar="TARGET_CLIP[:INDEX]")
    sp.add_argument("--method", default=None)
    sp.add_argument("--layout", choices=["target", "side-by-side"], default="target")
    sp.add_argument("--landmarks", action="store_true", help="overlay the transferred landmarks")
    sp.add_argument("--out", required=True, metavar="FILE.mp4")

    add("run", _pipeline_command("run"), "every step with defaults, end to end")

    from .batch import add_batch_arguments, add_executor_arguments  # issue 18: batch on Dask

    add_executor_arguments(sub.choices["track"])
    add_batch_arguments(add("batch", _batch_command, "many transfers as jobs on Dask (resumable)"))
    return p


def main(argv=None) -> int:
    """Entry point of the ``aamcore`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except AamError as e:
        sys.stderr.write(f"aamcore {args.command}: error: {e}\n")
        return getattr(e, "exit_code", EXIT_USER_ERROR)  # batch: 1 when some jobs failed
    except KeyboardInterrupt:
        sys.stderr.write(f"aamcore {args.command}: interrupted\n")
        return 130
    if args.json:
        # Strict JSON: NaN (e.g. the correlation of a constant signal) becomes null.
        print(json.dumps(_finite(result if result is not None else {}), default=_json_default, allow_nan=False))
    return 0


def _finite(o):
    """``o`` with every non-finite float replaced by None (JSON has no NaN)."""
    import math

    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
