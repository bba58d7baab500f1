"""Any footage (issue 13, item 5): the wild clips as a user's camera would have written them.

Each variant is made from a real clip of ``../shared/data/wild`` by resizing, cropping or
padding its frames, changing its frame rate or its container and codecs (PyAV, the
audio carried along), with the reference landmarks moved by the same geometric
transform.  Then the wild benchmark's user path through the CLI runs on it (``init``,
every 10th frame imported as annotations, the whole track as ``--reference``,
``build``, ``track`` with SIC, ``evaluate``), next to the same path on the original
clip in the same run, and two transfers with export go onto the HD variants.

    python benchmarks/footage.py --json                 # all variants, the two transfers
    python benchmarks/footage.py --variants s18_portrait --transfers ''

Per variant: the size, fps and frame count ``aamcore init`` probed (against what was
written), NME mean / p95 / max over the non-annotated frames, lost fraction, frames over
0.06 not flagged lost, SIC frames/s, peak resident memory of ``build`` and ``track``; for
the original clip the same.  Per transfer: the whole ``aamcore transfer`` rate, its peak
memory and what the written MP4 holds (size, fps, frames, audio duration).  The variants
are written with x264 ``veryfast`` (crf 16) or the container's own codec: their making is
not timed.

Needs ``../shared/data`` (or ``AAM_SHARED_DATA``); the wild clips are never copied into
the repository.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _results
from wild import WILD, annotated_project, per_frame, points_array, reference_points, transfer_project

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Variant:
    """How a variant is made from a wild clip.

    ``scale`` resizes every frame (``INTER_AREA`` down, ``INTER_CUBIC`` up); then the
    frame is cropped or padded (edge reflection, as a wider scene would continue) to
    ``size`` around the face's median centre; ``repeat`` writes every frame that many
    times at ``fps`` (a 60 fps camera on a 30 fps clip); the audio is re-encoded with
    ``acodec`` (``None``: the variant has none).
    """

    clip: str
    what: str
    suffix: str
    container: str
    vcodec: str
    acodec: str | None
    scale: float = 1.0
    size: tuple[int, int] | None = None  # (width, height) after scaling
    fps: Fraction | None = None  # None: the clip's own
    repeat: int = 1
    options: dict = field(default_factory=dict)
    turn: int = 0  # display-matrix turn (counter-clockwise degrees): frames stored turned back by it
    drop: tuple = ()  # frames left out, the others keeping their times: a variable frame rate


VARIANTS = {
    "s18_1080p": Variant("s18", "1920x1080 (s18 x1.5), face ~340 px", ".mp4", "mp4", "libx264", "aac", scale=1.5),
    "s18_portrait": Variant("s18", "1080x1920 phone portrait (s18 x2.2, cropped and padded), face ~500 px",
                            ".mp4", "mp4", "libx264", "aac", scale=2.2, size=(1080, 1920)),
    "s18_4k": Variant("s18", "3840x2160 (s18 x3), face ~680 px", ".mp4", "mp4", "libx264", "aac", scale=3.0),
    "d19_small": Variant("d19", "640x360, face ~80 px (d19 x0.32, padded)", ".mp4", "mp4", "libx264", "aac",
                         scale=0.32, size=(640, 360)),
    "d18_60fps": Variant("d18", "60 fps (each frame twice)", ".mp4", "mp4", "libx264", "aac",
                         fps=Fraction(60), repeat=2),
    "d3_mov": Variant("d3", "QuickTime .mov, 29.97 fps (30000/1001)", ".mov", "mov", "libx264", "aac",
                      fps=Fraction(30000, 1001)),
    "d0_flv": Variant("d0", "Flash video .flv (Sorenson H.263), 480x360, no audio", ".flv", "flv", "flv", None,
                      scale=360 / 512, size=(480, 360), options={"qscale": "3"}),
    "d9_avi": Variant("d9", "AVI, MPEG-4 part 2 + MP3", ".avi", "avi", "mpeg4", "libmp3lame",
                      options={"qscale": "3"}),
    "d9_phone": Variant("d9", "stored turned with a display matrix (a phone's -90 degrees), plays 512x480", ".mp4",
                        "mp4", "libx264", "aac", turn=-90),
    "d3_vfr": Variant("d3", "variable frame rate (a phone in low light: 8 frames dropped in 4 bursts, "
                      "the sound running on)", ".mp4", "mp4", "libx264", "aac",
                      drop=(60, 61, 110, 150, 151, 152, 200, 201)),
    "d12_mpg": Variant("d12", "MPEG-2 program stream .mpg + MP2, 25 fps", ".mpg", "mpeg", "mpeg2video", "mp2",
                       options={"qscale": "3"}),
}

#: Transfers with export (source variant or clip, target variant or clip): onto the HD ones, and a
#: variable-rate source (is every exported frame at its source frame's time?).
TRANSFERS = "d3:s18_portrait,d18_60fps:s18_1080p,d3_vfr:d18"

#: Audio sample rates each audio encoder here accepts (the first is used if the clip's is not).
AUDIO_RATES = {"aac": (48000, 44100), "libmp3lame": (44100, 48000), "mp2": (48000, 44100)}


def _geometry(v: Variant, width: int, height: int, centre: np.ndarray):
    """(scaled size, crop/pad offset (ox, oy), output size): frame pixel x maps to
    ``(x + 0.5) * scale - 0.5 - ox``."""
    sw, sh = int(round(width * v.scale)), int(round(height * v.scale))
    sw, sh = sw + sw % 2, sh + sh % 2  # yuv420p needs even sizes
    out = v.size or (sw, sh)
    c = (centre + 0.5) * v.scale - 0.5
    ox = int(round(c[0] - out[0] / 2)) if out[0] < sw else -((out[0] - sw) // 2)
    oy = int(round(c[1] - out[1] / 2)) if out[1] < sh else -((out[1] - sh) // 2)
    ox = min(max(ox, 0), sw - out[0]) if out[0] < sw else ox
    oy = min(max(oy, 0), sh - out[1]) if out[1] < sh else oy
    return (sw, sh), (ox, oy), out


def _frame(img: np.ndarray, v: Variant, scaled, offset, out) -> np.ndarray:
    if v.scale != 1:
        img = cv2.resize(img, scaled, interpolation=cv2.INTER_AREA if v.scale < 1 else cv2.INTER_CUBIC)
    ox, oy = offset
    # Pad (reflecting the scene) where the output reaches beyond the scaled frame, then crop.
    pl, pt = max(-ox, 0), max(-oy, 0)
    pr, pb = max(ox + out[0] - scaled[0], 0), max(oy + out[1] - scaled[1], 0)
    if pl or pt or pr or pb:
        img = cv2.copyMakeBorder(img, pt, pb, pl, pr, cv2.BORDER_REFLECT_101)
    x0, y0 = ox + pl, oy + pt
    return np.ascontiguousarray(img[y0:y0 + out[1], x0:x0 + out[0]])


def make_variant(name: str, v: Variant, work: Path) -> tuple[Path, Path, np.ndarray]:
    """Write the variant's video and its reference track JSON; return them and the points."""
    doc = json.loads((WILD / f"{v.clip}.landmarks.json").read_text())
    pts = points_array(doc["points"])
    centre = np.nanmedian(pts.reshape(-1, 2), axis=0)
    video = work / f"{name}{v.suffix}"
    with av.open(str(WILD / f"{v.clip}.mp4")) as inp:
        vs_in = inp.streams.video[0]
        fps = v.fps or Fraction(vs_in.average_rate)
        scaled, offset, out = _geometry(v, vs_in.codec_context.width, vs_in.codec_context.height, centre)
        with av.open(str(video), "w", format=v.container) as dst:
            # Every stream is added before the first packet is muxed (the header is
            # written then; a stream added after it crashes FFmpeg).
            vs = dst.add_stream(v.vcodec, rate=fps)
            # A turned variant stores its frames the other way round (a phone's portrait
            # clip as landscape frames) and says how to show them in the display matrix.
            stored = (out[1], out[0]) if v.turn % 180 else out
            vs.width, vs.height, vs.pix_fmt = stored[0], stored[1], "yuv420p"
            if v.turn:
                vs.set_display_rotation(v.turn)
            vs.options = {"crf": "16", "preset": "veryfast"} if v.vcodec == "libx264" else dict(v.options)
            audio = _AudioCopy(WILD / f"{v.clip}.mp4", dst, v.acodec) if v.acodec and _has_audio(v.clip) else None
            n = 0
            kept = []
            for i, f in enumerate(inp.decode(video=0)):
                if i in v.drop:
                    continue
                kept.append(i)
                img = _frame(f.to_ndarray(format="rgb24"), v, scaled, offset, out)
                if v.turn:
                    img = np.ascontiguousarray(np.rot90(img, -v.turn // 90))
                for _ in range(v.repeat):
                    frame = av.VideoFrame.from_ndarray(img, format="rgb24")
                    frame.pts = i if v.drop else n  # a dropped frame leaves a gap in time
                    frame.time_base = 1 / fps
                    n += 1
                    for p in vs.encode(frame):
                        dst.mux(p)
            for p in vs.encode(None):
                dst.mux(p)
            if audio:
                audio.run()
    moved = (pts[kept] + 0.5) * v.scale - 0.5 - np.array(offset, dtype=np.float64)
    moved = np.repeat(moved, v.repeat, axis=0)
    doc.update({"clip": name, "width": out[0], "height": out[1], "fps": float(fps), "n_frames": len(moved),
                "sha256": hashlib.sha256(video.read_bytes()).hexdigest(),
                "points": [None if not np.isfinite(p).all() else p.round(3).tolist() for p in moved]})
    doc.pop("boxes", None)
    lm = work / f"{name}.landmarks.json"
    lm.write_text(json.dumps(doc))
    return video, lm, moved


def _has_audio(clip: str) -> bool:
    with av.open(str(WILD / f"{clip}.mp4")) as f:
        return bool(f.streams.audio)


class _AudioCopy:
    """The audio of ``src`` re-encoded with ``codec`` into the open container ``dst``."""

    def __init__(self, src: Path, dst, codec: str):
        self.src, self.dst = src, dst
        with av.open(str(src)) as inp:
            cc = inp.streams.audio[0].codec_context
            rate, channels = cc.sample_rate, cc.channels
        rates = AUDIO_RATES[codec]
        self.rate = rate if rate in rates else rates[0]
        self.layout = "mono" if channels == 1 else "stereo"
        self.stream = dst.add_stream(codec, rate=self.rate, layout=self.layout)

    def run(self) -> None:
        st = self.stream
        fmt = st.codec_context.codec.audio_formats[0].name
        res = av.AudioResampler(format=fmt, layout=self.layout, rate=self.rate,
                                frame_size=st.codec_context.frame_size or None)
        with av.open(str(self.src)) as inp:
            for f in inp.decode(audio=0):
                f.pts = None
                for r in res.resample(f):
                    for p in st.encode(r):
                        self.dst.mux(p)
        for r in res.resample(None):
            for p in st.encode(r):
                self.dst.mux(p)
        for p in st.encode(None):
            self.dst.mux(p)


#: Runs ``python -m aamcore ...`` and reports the process's peak resident memory on stderr:
#: ``VmHWM`` of /proc/self/status, the high-water mark of this program's own memory
#: (``getrusage``'s ``ru_maxrss`` would not do: Linux carries the parent's peak over fork
#: and exec, so every child reported at least this benchmark's own 928 MB).
#: An atexit handler, as the command ends with ``os._exit`` once its atexit handlers have run
#: (``aamcore.cli.main.console_main``: a ``finally`` here would never run).
_PEAK = ("import atexit, runpy, sys\n"
         "def peak():\n"
         "    hwm = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM:')]\n"
         "    print('peak_rss_kb', hwm[0] if hwm else -1, file=sys.stderr, flush=True)\n"
         "atexit.register(peak)\n"
         "sys.argv = ['aamcore', *sys.argv[1:]]\n"
         "runpy.run_module('aamcore', run_name='__main__', alter_sys=True)\n")


def cli_peak(*args, json_out=False):
    """:func:`wild.cli` that also returns the command's peak resident memory in MB."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-c", _PEAK, *map(str, args)] + (["--json"] if json_out else [])
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(f"aamcore {' '.join(map(str, args))} failed:\n{r.stderr[-3000:]}")
    kb = [int(line.split()[1]) for line in r.stderr.splitlines() if line.startswith("peak_rss_kb ")]
    return (json.loads(r.stdout) if json_out else None), round(kb[-1] / 1024, 1)


def run_clip(name: str, video: Path, lm: Path, ref: np.ndarray, work: Path) -> dict:
    """The wild benchmark's user path (SIC) on one clip; what ``init`` probed."""
    proj = work / f"project_{name}"
    annotated_project(proj, video, lm)
    t0 = time.perf_counter()
    _, build_mb = cli_peak("build", proj, "--subject", "src")
    _, track_mb = cli_peak("track", proj, "--subject", "src", "--algorithm", "sic")
    out = {"build_track_s": round(time.perf_counter() - t0, 1), "build_peak_mb": build_mb,
           "track_peak_mb": track_mb}
    r = per_frame(proj, "src", video.stem, ref)
    r.pop("errors")
    out.update(r)
    manifest = json.loads((proj / "project.json").read_text())
    info = manifest["subjects"]["src"]["clips"][video.stem]
    out["probed"] = {k: info.get(k) for k in ("width", "height", "fps", "n_frames", "has_audio")}
    return out


def probe_export(path: Path) -> dict:
    with av.open(str(path)) as f:
        v = f.streams.video[0]
        n = sum(1 for _ in f.decode(video=0))
        out = {"width": v.codec_context.width, "height": v.codec_context.height, "fps": float(v.average_rate),
               "frames": n, "audio_s": None}
    with av.open(str(path)) as f:
        if f.streams.audio:
            a = f.streams.audio[0]
            out["audio_s"] = round(sum(fr.samples for fr in f.decode(audio=0)) / a.codec_context.sample_rate, 3)
    out["video_s"] = round(out["frames"] / out["fps"], 3)
    return out


def run_transfer(src: str, tgt: str, made: dict, work: Path) -> dict:
    """Source ``src`` onto target ``tgt`` (variants or wild clips), the wild benchmark's path."""
    def clip(name):
        return made[name][:2] if name in made else (WILD / f"{name}.mp4", WILD / f"{name}.landmarks.json")
    (sv, sl), (tv, tl) = clip(src), clip(tgt)
    proj = work / f"transfer_{src}_{tgt}"
    transfer_project(proj, (sv, sl), (tv, tl))
    out_path = proj / "exports" / f"{src}_on_{tgt}.mp4"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    r, peak = cli_peak("transfer", proj, "--clip", sv.stem, "--method", "sparse", "--out", out_path, json_out=True)
    wall = time.perf_counter() - t0
    with av.open(str(sv)) as f:
        s = f.streams.video[0]
        src_fps = float(s.average_rate)
    with av.open(str(tv)) as f:
        s = f.streams.video[0]
        tgt_size = [s.codec_context.width, s.codec_context.height]
    from aamcore.io.video.reader import VideoReader

    with VideoReader(sv) as a, VideoReader(out_path) as b:  # each frame at its source frame's time?
        ta, tb = a.frame_times(), b.frame_times()
    k = min(len(ta), len(tb))
    return {"source": src, "target": tgt, "frames": r.get("frames"), "transfer_fps": r.get("transfer_fps"),
            "transfer_wall_s": round(wall, 2), "transfer_peak_mb": peak, "export": probe_export(out_path),
            "expected": {"size": tgt_size, "fps": src_fps}, "load_average": os.getloadavg(),
            "variable_frame_rate": r.get("variable_frame_rate"),
            "frame_time_error_max_s": round(float(np.abs(ta[:k] - tb[:k]).max()), 4),
            # what a constant rate (frame i at i / fps) would have been off by: the drift
            "constant_rate_error_max_s": round(float(np.abs(ta - np.arange(len(ta)) / src_fps).max()), 4)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated, of: " + ", ".join(VARIANTS))
    ap.add_argument("--no-originals", action="store_true", help="do not track the original clips for comparison")
    ap.add_argument("--transfers", default=TRANSFERS, help="SOURCE:TARGET pairs ('' for none)")
    ap.add_argument("--keep", metavar="DIR", help="keep the variants and projects in DIR")
    args = ap.parse_args(argv)
    run = _results.Run("footage", argv)
    names = [n for n in args.variants.split(",") if n]
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        ap.error(f"unknown variant(s) {', '.join(unknown)}; known: {', '.join(VARIANTS)}")
    pairs = [p.split(":") for p in args.transfers.split(",") if p]
    for p in pairs:
        names += [n for n in p if n in VARIANTS and n not in names]
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="footage_"))
    work.mkdir(parents=True, exist_ok=True)
    res: dict = {"load_average_start": os.getloadavg(), "variants": {}, "originals": {}, "transfers": {}}
    t0 = time.perf_counter()
    made = {}
    try:
        for n in names:
            v = VARIANTS[n]
            print(f"[footage] {n}: {v.what} ...", file=sys.stderr, flush=True)
            made[n] = make_variant(n, v, work)
            video, lm, ref = made[n]
            doc = json.loads(lm.read_text())
            row = {"clip": v.clip, "what": v.what, "file": video.name,
                   "written": {"width": doc["width"], "height": doc["height"], "fps": doc["fps"],
                               "n_frames": len(ref), "has_audio": bool(v.acodec) and _has_audio(v.clip)},
                   "face_width_px": float(np.nanmedian(np.ptp(ref[:, :17, 0], axis=1)))}
            row.update(run_clip(n, video, lm, ref, work))
            res["variants"][n] = row
            if not args.no_originals and v.clip not in res["originals"]:
                lm = WILD / f"{v.clip}.landmarks.json"
                o = run_clip(v.clip, WILD / f"{v.clip}.mp4", lm, reference_points(lm), work)
                res["originals"][v.clip] = o
        for a, b in pairs:
            print(f"[footage] transfer {a} -> {b} ...", file=sys.stderr, flush=True)
            try:
                res["transfers"][f"{a}:{b}"] = run_transfer(a, b, made, work)
            except RuntimeError as e:  # record it, keep the tracking results
                res["transfers"][f"{a}:{b}"] = {"error": str(e)[-1500:]}
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    res["load_average_end"] = os.getloadavg()
    res["seconds"] = round(time.perf_counter() - t0, 1)
    run.finish(res, save=args.save, print_json=args.json)
    if not args.json:
        print_table(res)


def print_table(res: dict) -> None:
    print(f"{'variant':13s} {'probed':>22s} {'face':>5s} {'mean':>7s} {'p95':>7s} {'max':>7s} {'lost':>5s} "
          f"{'>.06':>4s} {'fps':>6s} {'MB':>6s} | original mean / p95")
    for n, r in res["variants"].items():
        p = r["probed"]
        o = res["originals"].get(r["clip"], {})
        probed = f"{p['width']}x{p['height']}@{p['fps']:.3f}x{p['n_frames']}"
        print(f"{n:13s} {probed:>22s} {r['face_width_px']:5.0f} {r['nme_mean']:7.4f} {r['nme_p95']:7.4f} "
              f"{r['nme_max']:7.4f} {r['lost_fraction']:5.2f} {r['over_006_not_lost']:4d} {r['fps']:6.1f} "
              f"{r.get('track_peak_mb', float('nan')):6.0f} | "
              f"{o.get('nme_mean', float('nan')):.4f} / {o.get('nme_p95', float('nan')):.4f}")
    for pair, t in res["transfers"].items():
        if "error" in t:
            print(f"transfer {pair}: FAILED {t['error'][-400:]}")
            continue
        e = t["export"]
        print(f"transfer {pair}: {t['frames']} frames at {t['transfer_fps']} frames/s, "
              f"peak {t.get('transfer_peak_mb')} MB; export {e['width']}x"
              f"{e['height']} @ {e['fps']:.3f} fps, {e['frames']} frames, video {e['video_s']} s, audio "
              f"{e['audio_s']} s (expected {t['expected']})")
    print(f"{res['seconds']} s")


if __name__ == "__main__":
    main()
