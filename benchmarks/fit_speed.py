"""Fitting speed and accuracy of aamcore's AAM fitters on the GRID demo data.

Protocol (the project's demo models):

- s1 model from every 5th frame (0, 5, ..., 70) of pripzn swwv9a lgbs8p bbaz5s swwj1a swiu6p;
  s23 model from every 2nd frame of priazn lrwp9a.
- Evaluation on every other frame of those clips plus all frames of the unseen s1 clips
  bbaf2n lrbr4n, against the dlib reference landmarks (NME: mean point-to-point error /
  outer-eye-corner distance).
- ``perturbed``: one independent fit per evaluation frame from the reference shape under a
  fixed-seed random similarity (scale ±4 %, rotation ±4°, translation ±5 % of face size).
- ``tracking``: ``track_clip`` on every clip (training clips with their training frames as
  annotations, unseen clips from a face detection); NME on non-annotated frames only.
- ``tracking_from_perturbed_start``: ``track_clip`` on every clip with no annotation, the
  first frame started from its perturbed reference shape; NME on every frame not used to
  build the model.

Timings are medians; wall-clock rates depend on the machine's load, so CPU-time rates
(``time.process_time``, this process only, BLAS limited to one thread) are given too.

Usage::

    python benchmarks/fit_speed.py [--json] [--save] [--subjects s1 s23] [--algorithms sic fast]

``--save`` writes ``benchmarks/results/fit_speed.json`` (with provenance, ``_results.py``).
Data: ``_data.py`` (the shared GRID clips and dlib reference landmarks).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import _data as D  # noqa: E402
import _results  # noqa: E402
from aamcore.fitting.fitter import Fitter  # noqa: E402
from aamcore.fitting.measures import nme, summary  # noqa: E402
from aamcore.fitting.tracking import track_clip  # noqa: E402
from aamcore.model.aam import AAM, build_aam, to_grey  # noqa: E402
from aamcore.threads import single_threaded_blas  # noqa: E402


def _r(x, n=4):
    return None if x is None else round(float(x), n)


def _summ(errors, ids=None):
    s = summary(errors, ids)
    return {k: (_r(v, 5) if isinstance(v, float) else v) for k, v in s.items()}


def per_iteration_ms(fitter: Fitter, image, points, repeats: int = 200) -> dict:
    """Median cost of one iteration at each pyramid level (sample + update + composition)."""
    out = {}
    grey = to_grey(image)
    from aamcore.model.aam import points_to_level, pyramid_level

    with single_threaded_blas():
        for lv in fitter.levels:
            img, f = pyramid_level(grey, lv.scale)
            s = points_to_level(points, f)
            iw = lv.sample(img, s)
            lam = lv.appearance(iw)
            ts = []
            c0 = time.process_time()
            for _ in range(repeats):
                t0 = time.perf_counter()
                iw = lv.sample(img, s)
                if fitter.algorithm == "sic":
                    dp, _, _ = lv.sic_step(iw, lam)
                else:
                    dp, _ = lv.po_step(iw)
                fitter._project(lv.compose(s, dp * 0))
                ts.append(time.perf_counter() - t0)
            cpu = (time.process_time() - c0) / repeats
            out[f"scale_{lv.scale:g}"] = {"ms": _r(np.median(ts) * 1e3, 3), "cpu_ms": _r(cpu * 1e3, 3),
                                          "pixels": lv.N,
                                          "appearance_modes": lv.m, "warp_params": lv.P}
    return out


def run_subject(speaker: str, algorithms, seed: int = 0) -> dict:
    t0 = time.perf_counter()
    images, shapes, _ = D.training_set(speaker)
    t_decode = time.perf_counter() - t0
    t0 = time.perf_counter()
    aam = build_aam(images, shapes)
    t_build = time.perf_counter() - t0
    # Save and load (masks and barycentric tables are recomputed on load).
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{speaker}.aam.npz"
        aam.save(path)
        w, c = time.perf_counter(), time.process_time()
        AAM.load(path)
        t_load = (time.perf_counter() - w, time.process_time() - c)
    # How much the dlib reference itself moves between consecutive frames (real motion
    # plus the predictor's jitter): the floor under which NME differences mean little.
    clips, train_idx, unseen = D.SUBJECTS[speaker]
    steps = np.concatenate([nme(D.landmarks(speaker, c)[1:], D.landmarks(speaker, c)[:-1])
                            for c in list(clips) + list(unseen)])
    res = {"annotated_frames": aam.n_train, "modes": aam.n_modes,
           "load_s": _r(t_load[0], 3), "load_cpu_s": _r(t_load[1], 3),
           "reference_consecutive_frame_nme": {"mean": _r(steps.mean(), 5),
                                               "median": _r(np.median(steps), 5),
                                               "p95": _r(np.quantile(steps, 0.95), 5),
                                               "frames": int(len(steps))},
           "fitting_modes": [lv.appearance.n_modes for lv in aam.levels],
           "reference_pixels": aam.reference.n_pixels,
           "decode_s": _r(t_decode, 2), "build_s": _r(t_build, 2),
           "decode_and_build_s": _r(t_decode + t_build, 2), "algorithms": {}}
    for alg in algorithms:
        w, c = time.perf_counter(), time.process_time()
        fitter = Fitter(aam, alg)
        t_setup = (time.perf_counter() - w, time.process_time() - c)
        # ---- perturbed starts, one independent fit per evaluation frame
        rng = np.random.default_rng(seed)
        errs, starts, ids, walls, cpus, iters, conv = [], [], [], [], [], [], []
        for clip, idx in D.held_out(speaker):
            fr, lm = D.frames(speaker, clip), D.landmarks(speaker, clip)
            for i in idx:
                init = D.perturb(lm[i], rng)
                w, c = time.perf_counter(), time.process_time()
                r = fitter.fit(fr[i], init)
                walls.append(time.perf_counter() - w)
                cpus.append(time.process_time() - c)
                iters.append(r.n_iters)
                conv.append(r.converged)
                errs.append(nme(r.points, lm[i]))
                starts.append(nme(init, lm[i]))
                ids.append(f"{clip}:{i}")
        walls, cpus, iters = np.array(walls), np.array(cpus), np.array(iters)
        pert = {"nme": _summ(errs, ids), "start_nme_mean": _r(np.mean(starts), 5),
                "ms_per_fit": _r(np.median(walls) * 1e3, 2),
                "cpu_ms_per_fit": _r(np.median(cpus) * 1e3, 2),
                "fits_per_s": _r(1 / np.median(walls), 1), "cpu_fits_per_s": _r(1 / np.median(cpus), 1),
                "iters_mean": _r(iters.mean(), 2), "converged_fraction": _r(np.mean(conv), 3),
                "ms_per_iter": _r(np.median(walls / iters) * 1e3, 3),
                "cpu_ms_per_iter": _r(np.median(cpus / iters) * 1e3, 3)}
        # ---- tracking every clip
        terrs, tids, n_frames, wall, cpu, lost = [], [], 0, 0.0, 0.0, 0
        per_clip = {}
        for clip in list(clips) + list(unseen):
            fr, lm = D.frames(speaker, clip), D.landmarks(speaker, clip)
            ann = {i: lm[i] for i in train_idx} if clip in clips else {}
            w, c = time.perf_counter(), time.process_time()
            tr = track_clip(aam, fr, ann, alg, fitter=fitter)
            dw, dc = time.perf_counter() - w, time.process_time() - c
            assert all(np.array_equal(tr.points[i], p) for i, p in ann.items())
            e = nme(tr.points, lm)[~tr.annotated]
            terrs += list(e)
            tids += [f"{clip}:{i}" for i in np.flatnonzero(~tr.annotated)]
            n_frames += len(fr)
            wall += dw
            cpu += dc
            lost += int(tr.lost.sum())
            per_clip[clip] = {"nme_mean": _r(e.mean(), 5), "nme_max": _r(e.max(), 5),
                              "fps": _r(len(fr) / dw, 1), "annotated": len(ann),
                              "unseen": clip in unseen,
                              # RMS grey residual of the fitted (non-annotated) frames
                              "residual_median": _r(np.median(tr.fit_error[~tr.annotated]), 3)}
        res_seen = [v["residual_median"] for k, v in per_clip.items() if not v["unseen"]]
        res_unseen = [v["residual_median"] for k, v in per_clip.items() if v["unseen"]]
        track = {"nme": _summ(terrs, tids), "frames": n_frames, "lost": lost,
                 "fps": _r(n_frames / wall, 1), "cpu_fps": _r(n_frames / cpu, 1),
                 "residual_median_training_clips": _r(np.median(res_seen), 3) if res_seen else None,
                 "residual_median_unseen_clips": _r(np.median(res_unseen), 3) if res_unseen else None,
                 "clips": per_clip}
        # The reference's own step at the worst tracked frame (is the error the fit's?)
        wc, wi = track["nme"]["worst"].rsplit(":", 1) if track["nme"].get("worst") else (None, None)
        if wc is not None:
            lm, wi = D.landmarks(speaker, wc), int(wi)
            track["worst_frame_reference_step_nme"] = [
                _r(nme(lm[wi], lm[wi - 1]), 5) if wi > 0 else None,
                _r(nme(lm[wi + 1], lm[wi]), 5) if wi + 1 < len(lm) else None]
        # ---- tracking every clip without annotations, from a perturbed first frame
        rng = np.random.default_rng(seed + 1)
        perrs, pids, lost_p = [], [], 0
        for clip in list(clips) + list(unseen):
            fr, lm = D.frames(speaker, clip), D.landmarks(speaker, clip)
            tr = track_clip(aam, fr, None, alg, fitter=fitter, initial_points=D.perturb(lm[0], rng))
            keep = np.ones(len(fr), bool)
            if clip in clips:
                keep[list(train_idx)] = False  # frames in the model are not evaluated
            perrs += list(nme(tr.points, lm)[keep])
            pids += [f"{clip}:{i}" for i in np.flatnonzero(keep)]
            lost_p += int(tr.lost.sum())
        track_pert = {"nme": _summ(perrs, pids), "lost": lost_p}
        fr, lm = D.frames(speaker, clips[0]), D.landmarks(speaker, clips[0])
        res["algorithms"][alg] = {"setup_s": _r(t_setup[0], 3), "setup_cpu_s": _r(t_setup[1], 3),
                                  "perturbed": pert, "tracking": track,
                                  "tracking_from_perturbed_start": track_pert,
                                  "per_iteration": per_iteration_ms(fitter, fr[1], lm[1])}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    _results.add_arguments(ap)
    ap.add_argument("--subjects", nargs="+", default=["s1", "s23"])
    ap.add_argument("--algorithms", nargs="+", default=["sic", "fast"])
    args = ap.parse_args(argv)
    D.require_shared_data()
    run = _results.Run("fit_speed")
    out = {"protocol": {"perturbed": "one fit per evaluation frame from the reference shape under a "
                                     "fixed-seed (0) random similarity: scale +-4 %, rotation +-4 deg, "
                                     "translation +-5 % of the face size",
                        "tracking": "track_clip on every clip; training clips with their training "
                                    "frames as annotations, unseen clips from a face detection; NME "
                                    "on non-annotated frames",
                        "times": "medians; CPU = process time, BLAS limited to one thread"},
           "subjects": {}}
    for sp in args.subjects:
        out["subjects"][sp] = run_subject(sp, args.algorithms)
        print(f"fit_speed: {sp} done", file=sys.stderr)
    run.finish(out, save=args.save, print_json=args.json)
    if not args.json:
        for sp, r in out["subjects"].items():
            print(f"{sp}: modes {r['modes']} fitting modes {r['fitting_modes']} "
                  f"decode+build {r['decode_and_build_s']} s")
            for alg, a in r["algorithms"].items():
                p, t = a["perturbed"], a["tracking"]
                print(f"  {alg:4s} perturbed: NME mean {p['nme']['mean']:.4f} p95 {p['nme']['p95']:.4f} "
                      f"max {p['nme']['max']:.4f}; {p['ms_per_fit']} ms/fit ({p['cpu_ms_per_fit']} CPU), "
                      f"{p['ms_per_iter']} ms/iter, {p['iters_mean']} iters")
                print(f"       tracking : NME mean {t['nme']['mean']:.4f} p95 {t['nme']['p95']:.4f} "
                      f"max {t['nme']['max']:.4f}; {t['fps']} fps ({t['cpu_fps']} CPU), lost {t['lost']}")
                q = a["tracking_from_perturbed_start"]
                print(f"       tracking from a perturbed start, no annotations: NME mean "
                      f"{q['nme']['mean']:.4f} p95 {q['nme']['p95']:.4f} max {q['nme']['max']:.4f}, lost {q['lost']}")
                print(f"       per iteration: {a['per_iteration']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
