"""The ``wreath`` command line.

This module and :mod:`perception.io` are the only places that touch files or
the terminal.  Every :class:`~perception.errors.WreathError` becomes one line
on stderr and exit status 2; anything else is an internal error (status 1,
traceback only with ``WREATH_DEBUG=1``).  Heavy packages (pgmpy, PyMC, ArviZ,
matplotlib) are imported inside the commands that need them, so that
``wreath --help`` answers at once.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from perception.errors import WreathError, ParameterError

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("wreath")
    except Exception:  # pragma: no cover - running from a source tree
        return "0+unknown"


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line and exit status 2."""

    def error(self, message):  # noqa: D401 - argparse API
        raise _UsageError(f"{self.prog}: {message} (see '{self.prog} --help')")


class _UsageError(WreathError):
    pass


def _add_scan_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--intrinsics", metavar="FX,FY,CX,CY",
                   help="camera intrinsics in pixels; overrides the sidecar JSON "
                        "(default: sidecar, else Kinect v1 525,525,319.5,239.5)")
    p.add_argument("--depth-scale", type=float, metavar="UNITS_PER_M",
                   help="depth units per metre of 16-bit images (1000 = mm, the default; "
                        "5000 = TUM RGB-D); overrides the sidecar JSON")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``wreath`` (exposed for tests and docs)."""
    p = _Parser(prog="wreath",
                description="Wreath: probabilistic concept inference for robots. Depth scans "
                            "and point clouds -> symmetries -> wreath-product trees -> "
                            "Bayesian networks -> concepts with probabilities.")
    p.add_argument("--version", action="version", version=f"wreath {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("synth", help="synthesize a Kinect-like depth scan with ground truth")
    s.add_argument("kind", choices=["box", "cube", "prism", "cylinder", "sphere", "scene"])
    s.add_argument("--out", required=True, help="output 16-bit PNG (mm); sidecar .json, "
                   ".truth.json and .labels.png are written beside it")
    s.add_argument("--size", type=float, nargs="+", metavar="M",
                   help="dimensions in metres: box W D H; cube S; prism A B H; "
                        "cylinder R H; sphere R")
    s.add_argument("--angle", type=float, metavar="DEG",
                   help="prism base angle alpha in [15, 165] deg (default 60; a = b gives a rhombus)")
    s.add_argument("--distance", type=float, default=1.0,
                   help="camera distance to the object (scene) centre, m (default 1.0)")
    s.add_argument("--elevation", type=float, default=35.0,
                   help="camera elevation above the table, (0, 90] deg (default 35)")
    s.add_argument("--azimuth", type=float, default=30.0, help="camera azimuth, deg (default 30)")
    s.add_argument("--yaw", type=float, default=0.0,
                   help="object rotation about the table normal, deg (not for 'scene')")
    s.add_argument("--objects", type=int, default=None,
                   help="number of objects for 'scene', 1-8 (default 3)")
    s.add_argument("--noise", choices=["kinect", "none"], default="kinect",
                   help="Kinect v1 noise model (default) or exact depth")
    s.add_argument("--seed", type=int, default=0, help="seed of the noise (and of 'scene')")
    s.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="camera intrinsics (default Kinect v1)")
    s.set_defaults(func=_cmd_synth)

    d = sub.add_parser("demo", help="synthesize a scene of each kind and classify it")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--keep", metavar="DIR", help="keep the synthesized scans in DIR")
    d.set_defaults(func=_cmd_demo)

    g = sub.add_parser("segment", help="segment scans into support, objects and faces")
    g.add_argument("scans", nargs="+", metavar="SCAN")
    g.add_argument("--json", action="store_true", help="print the JSON document")
    g.add_argument("--out", help="for a point cloud: write it with a label per point (PLY) "
                                 "and a picture beside it")
    _add_scan_options(g)
    g.set_defaults(func=_cmd_segment)

    f = sub.add_parser("figures", help="write the paper's figures for a scan as PNGs")
    f.add_argument("scan", metavar="SCAN")
    f.add_argument("--out", required=True, metavar="DIR")
    _add_scan_options(f)
    f.set_defaults(func=_cmd_figures)

    c = sub.add_parser("concept", help="print a concept template's wreath-product tree")
    c.add_argument("name", nargs="?", help="concept name (omit to list them)")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=_cmd_concept)

    k = sub.add_parser("classify", help="classify the objects of scans into concepts")
    k.add_argument("scans", nargs="+", metavar="SCAN")
    k.add_argument("--json", action="store_true", help="print the JSON document")
    k.add_argument("--priors", metavar="PATH", help="priors store (default: priors/default.json)")
    k.add_argument("--noise-model", metavar="PATH", help="calibrated noise model (default: "
                   "priors/noise.json when present)")
    _add_scan_options(k)
    k.set_defaults(func=_cmd_classify)

    u = sub.add_parser("update-priors", help="add the occurrences in scans to the priors store")
    u.add_argument("scans", nargs="+", metavar="SCAN")
    u.add_argument("--label", metavar="CONCEPT", help="object concept of every object in the scans")
    u.add_argument("--priors", metavar="PATH")
    _add_scan_options(u)
    u.set_defaults(func=_cmd_update_priors)

    i = sub.add_parser("inspect", help="show the compiled Bayesian network of an object")
    i.add_argument("scan", metavar="SCAN")
    i.add_argument("--object", type=int, default=0, metavar="N")
    i.add_argument("--out", metavar="PNG", help="draw the network with posteriors")
    i.add_argument("--dot", metavar="FILE", help="export the network as Graphviz DOT")
    i.add_argument("--priors", metavar="PATH")
    _add_scan_options(i)
    i.set_defaults(func=_cmd_inspect)

    n = sub.add_parser("calibrate", help="fit the depth-noise model to scans with PyMC")
    n.add_argument("scans", nargs="+", metavar="SCAN")
    n.add_argument("--out", default="priors/noise.json", metavar="PATH")
    n.add_argument("--plots", metavar="DIR", help="write ArviZ trace and posterior plots")
    n.add_argument("--draws", type=int, default=500)
    n.add_argument("--seed", type=int, default=0)
    _add_scan_options(n)
    n.set_defaults(func=_cmd_calibrate)

    w = sub.add_parser("compile", help="compile the numba kernels now (a fresh install does "
                                       "it on first use, about a minute, once)")
    w.set_defaults(func=_cmd_compile)
    return p


# ----------------------------------------------------------------------------- helpers
def _scan_kwargs(args) -> dict:
    return {"intrinsics": getattr(args, "intrinsics", None),
            "depth_scale": getattr(args, "depth_scale", None)}


def _load(path, args):
    """Read one scan with the command's ``--intrinsics``/``--depth-scale``.

    Every command that takes scans calls this first for each of them, so that a
    bad file fails with its one-line :class:`~perception.errors.WreathError`
    (exit status 2) before any other work is done.
    """
    from perception.io import load_scan
    return load_scan(path, **_scan_kwargs(args))


def _progress(iterable, total=None, desc=""):
    """A progress bar on stderr for loops that may take more than a second."""
    from tqdm import tqdm
    return tqdm(iterable, total=total, desc=desc, file=sys.stderr, leave=False,
                disable=(total is not None and total <= 1) or not sys.stderr.isatty(),
                mininterval=0.5)


def _print_json(doc) -> None:
    json.dump(doc, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


# ----------------------------------------------------------------------------- commands
def _cmd_synth(args) -> int:
    import math
    from perception import synth, io
    from perception.camera import KINECT_V1, parse_intrinsics
    out = Path(args.out)
    if out.suffix.lower() != ".png" or not out.stem:
        raise ParameterError(f"--out must name a .png file, got {args.out!r}")
    if out.is_dir():
        raise ParameterError(f"--out {args.out!r} is a directory; name a .png file")
    intr = parse_intrinsics(args.intrinsics) if args.intrinsics else KINECT_V1
    if not (math.isfinite(args.distance) and 0.3 <= args.distance <= 10.0):
        raise ParameterError(f"--distance must lie in [0.3, 10] m, got {args.distance}")
    if not (math.isfinite(args.elevation) and 0.0 < args.elevation <= 90.0):
        raise ParameterError(f"--elevation must lie in (0, 90] deg, got {args.elevation}")
    for name in ("azimuth", "yaw"):
        if not math.isfinite(getattr(args, name)):
            raise ParameterError(f"--{name} must be a finite number, got {getattr(args, name)}")
    kind = args.kind
    if kind == "scene":
        for opt, val in (("--size", args.size), ("--angle", args.angle)):
            if val is not None:
                raise ParameterError(f"{opt} does not apply to 'scene' (its objects get random "
                                     f"sizes from --seed)")
        if args.yaw != 0.0:
            raise ParameterError("--yaw does not apply to 'scene' (its objects get random yaws)")
        n = 3 if args.objects is None else args.objects
        if not 1 <= n <= 8:
            raise ParameterError(f"--objects must lie in [1, 8], got {n}")
        scan = synth.random_scene(args.seed, n_objects=n, distance_m=args.distance,
                                  noise=args.noise, elevation_deg=args.elevation,
                                  azimuth_deg=args.azimuth, intrinsics=intr)
        what = ", ".join(f"{o['kind']}" for o in scan.truth["objects"])
        what = f"scene of {n} object(s) ({what})"
    else:
        if args.objects is not None:
            raise ParameterError(f"--objects applies to 'scene' only, not to {kind!r}")
        if args.angle is not None and kind != "prism":
            raise ParameterError(f"--angle applies to 'prism' only, not to {kind!r}")
        if args.size is not None and len(args.size) != synth.SIZE_COUNTS[kind]:
            raise ParameterError(f"--size for {kind} wants {synth.SIZE_COUNTS[kind]} number(s) "
                                 f"({synth.SIZE_NAMES[kind]}, metres), got {len(args.size)}")
        obj = synth.SynthObject(kind, None if args.size is None else tuple(args.size),
                                args.angle if kind == "prism" else None, (0.0, 0.0), args.yaw)
        scan = synth.render_scene([obj], distance_m=args.distance, elevation_deg=args.elevation,
                                  azimuth_deg=args.azimuth, intrinsics=intr, noise=args.noise,
                                  seed=args.seed)
        dims = "x".join(f"{v:g}" for v in obj.size_m)
        angle = f" alpha {obj.angle_deg:g} deg" if kind == "prism" else ""
        what = f"{kind} {dims} m{angle} ({scan.truth['objects'][0]['concept']})"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ParameterError(f"--out {args.out}: cannot create the folder {out.parent} "
                             f"({err.strerror or type(err).__name__})") from None
    truth_path = out.with_suffix(".truth.json")
    labels_path = out.with_suffix(".labels.png")
    io.save_depth_png(str(out), scan.depth_m, scan.intrinsics, depth_scale=1000.0)
    io.write_json(str(truth_path), scan.truth)
    io.save_labels_png(str(labels_path), scan.object_ids, scan.face_ids)
    import numpy as np
    valid = int(np.isfinite(scan.depth_m).sum())
    print(f"wrote {out} ({intr.width}x{intr.height} uint16 mm, {valid} valid px) with "
          f"{out.with_suffix('.json').name}, {truth_path.name}, {labels_path.name}: {what} at "
          f"{args.distance:g} m, elevation {args.elevation:g} deg, azimuth {args.azimuth:g} deg, "
          f"noise {args.noise}, seed {args.seed}")
    return 0


def _cmd_demo(args) -> int:
    import time
    import numpy as np
    from perception import synth
    from bayes.engine import Engine
    t0 = time.perf_counter()
    scenes = synth.demo_scenes(args.seed)
    keep = Path(args.keep) if args.keep else None
    if keep is not None:
        from perception import io as _io
        try:
            keep.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ParameterError(f"--keep {keep}: cannot create the folder ({err.strerror})") from None
    engine = Engine()
    t1 = time.perf_counter()
    print(f"wreath demo (seed {args.seed}): {len(scenes)} synthesized Kinect scenes "
          f"({(t1 - t0):.1f} s)")
    print(f"  {'scene':<9} {'obj':>3}  {'truth':<9} {'predicted':<9} {'P':>6}  probabilities")
    n_ok = n_all = 0
    for i, (kind, sc) in enumerate(_progress(scenes, total=len(scenes), desc="demo")):
        if keep is not None:
            stem = keep / f"{i:02d}_{kind}"
            _io.save_depth_png(f"{stem}.png", sc.depth_m, sc.intrinsics)
            _io.write_json(f"{stem}.truth.json", sc.truth)
            _io.save_labels_png(f"{stem}.labels.png", sc.object_ids, sc.face_ids)
        res = engine.classify(sc)
        truth = list(sc.truth.get("objects", []))
        used = set()
        for o in res.objects:
            tc = "?"
            if truth:
                d = [np.linalg.norm(np.asarray(t["centroid_m"]) - np.asarray(o.centroid_m))
                     if j not in used else np.inf for j, t in enumerate(truth)]
                j = int(np.argmin(d))
                if np.isfinite(d[j]) and d[j] < 0.25:
                    used.add(j)
                    tc = truth[j]["concept"]
            probs = sorted(o.probabilities.items(), key=lambda kv: -kv[1])
            p = o.probabilities.get(o.concept, float("nan"))
            ok = tc == o.concept
            n_ok += ok
            n_all += 1
            print(f"  {kind:<9} {o.id:>3}  {tc:<9} {o.concept:<9} {p:6.3f}  "
                  + ", ".join(f"{c} {v:.3f}" for c, v in probs[:3]) + ("" if ok else "   <- wrong"))
        for j, t in enumerate(truth):
            if j not in used:
                n_all += 1
                print(f"  {kind:<9} {'-':>3}  {t['concept']:<9} {'(missed)':<9}")
    print(f"{n_ok}/{n_all} objects right in {time.perf_counter() - t0:.1f} s"
          + (f"; scans kept in {keep}" if keep is not None else ""))
    return EXIT_OK


def _cmd_segment(args) -> int:
    """Segment scans into support, objects and faces; print a table or the JSON document."""
    from perception.pipeline import segment_scan
    from perception.report import segmentation_to_dict
    # Every file is read (and rejected with one line) before any work is done.
    scans = [(path, _load(path, args)) for path in args.scans]
    if args.out and len(scans) != 1:
        raise ParameterError(f"--out takes one point cloud, got {len(scans)} scans")
    docs = []
    for path, scan in _progress(scans, total=len(scans), desc="segment"):
        seg = segment_scan(scan)
        doc = segmentation_to_dict(seg, path)
        try:  # each object's and face's wreath-product notation (concepts layer)
            from concepts.build import annotate_segment_dict
            annotate_segment_dict(doc, seg)
        except Exception:  # never let the notation break segmentation
            if os.environ.get("WREATH_DEBUG"):
                raise
        docs.append(doc)
        if args.out:
            if scan.organized:
                raise ParameterError(f"--out writes a labelled point cloud; {path} is an "
                                     "organized scan (use 'wreath figures' for its pictures)")
            # Unorganized clouds: the cloud with a label per point (shape index, -1 none)
            # and beside it a PNG of the points coloured by shape (the paper's Fig. 12).
            out = Path(args.out)
            if out.suffix.lower() != ".ply":
                raise ParameterError(f"--out must name a .ply file, got {args.out!r}")
            if not out.parent.is_dir():
                raise ParameterError(f"--out: folder {str(out.parent)!r} does not exist")
            from perception.io import save_ply
            from perception.cloud_figures import cloud_figure
            pts = scan.points_m.reshape(-1, 3)
            labels = seg.maps.get("point_labels")
            if labels is None or len(labels) != len(pts):
                raise WreathError(f"{path}: the segmentation holds no label per point")
            save_ply(out, pts, normals=scan.normals, colors=scan.colors, labels=labels)
            kinds = seg.maps.get("shape_kinds")
            cloud_figure(pts, labels, out.with_suffix(".png"), kinds=kinds,
                         title=f"{Path(path).name}: {len(kinds or ())} shapes, "
                               f"{len(seg.objects)} objects")
        if not args.json:
            _print_segmentation(doc)
    if args.json:
        _print_json({"scans": docs})
    return 0


def _fmt_vec(v, nd=3) -> str:
    return "(" + ", ".join("-" if x is None else f"{x:.{nd}f}" for x in (v or [])) + ")"


def _print_segmentation(doc: dict) -> None:
    """The readable table of ``wreath segment`` for one scan."""
    sup = doc["support"]
    n_obj = len(doc["objects"])
    ms = doc["timings_ms"].get("perception")
    print(f"{doc['scan']}: {n_obj} object{'s' if n_obj != 1 else ''}"
          + (f", {ms:.0f} ms" if ms is not None else ""))
    if sup is None:
        print("  support: none found")
    else:
        print(f"  support: normal {_fmt_vec(sup['normal'])}, offset {sup['offset_m']:.3f} m, "
              f"{sup['n_points']} points, rms {1000 * (sup['rms_m'] or 0):.1f} mm")
    for o in doc["objects"]:
        dims = " x ".join(f"{d:.3f}" for d in o["dimensions_m"] if d is not None)
        print(f"  object {o['id']}: centroid {_fmt_vec(o['centroid_m'])} m, size {dims} m, "
              f"{len(o['faces'])} face(s), {len(o['curved'])} curved, "
              f"{'complete' if o['complete'] else 'incomplete'}")
        for f in o["faces"]:
            sides = " ".join(f"{x:.3f}" for x in f["side_lengths_m"] if x is not None) or "-"
            angs = " ".join(f"{x:.1f}" for x in f["angles_deg"] if x is not None) or "-"
            print(f"    face {f['id']}: normal {_fmt_vec(f['normal'])}, {f['n_points']} pts, "
                  f"rms {1000 * (f['rms_m'] or 0):.1f} mm, sides [{sides}] m, "
                  f"angles [{angs}] deg, {'complete' if f['complete'] else 'incomplete'}")
        for c in o["curved"]:
            fit = "no primitive"
            if c["cylinder"]:
                fit = (f"cylinder r {c['cylinder']['radius_m']:.3f} m, "
                       f"h {c['cylinder']['height_m']:.3f} m")
            elif c["sphere"]:
                fit = f"sphere r {c['sphere']['radius_m']:.3f} m"
            print(f"    curved {c['id']}: {c['n_points']} pts, {fit}, "
                  f"{'complete' if c['complete'] else 'incomplete'}")


def _cmd_figures(args) -> int:
    """Segment one scan and write the paper's pictures of it as PNGs into --out."""
    scan = _load(args.scan, args)          # a bad file fails before any work
    from perception.pipeline import segment_scan
    from perception.figures import write_figures
    seg = segment_scan(scan)
    files = write_figures(scan, seg, args.out)
    for f in files:
        print(f)
    n_faces = sum(len(o.faces) for o in seg.objects)
    print(f"{len(files)} figures written to {args.out} ({len(seg.objects)} objects, "
          f"{n_faces} faces)", file=sys.stderr)
    return 0


def _cmd_concept(args) -> int:
    from concepts import library
    if not args.name:
        if args.json:
            _print_json({"concepts": [{"name": t.name, "level": t.level, "notation": t.notation}
                                      for t in library.templates()]})
            return EXIT_OK
        for level in ("face", "object"):
            print(f"{level} concepts:")
            for t in library.templates(level):
                print(f"  {t.name:<14} {t.notation}")
        print("(wreath concept NAME shows a concept's tree and what it asserts)")
        return EXIT_OK
    t = library.template(args.name)
    if args.json:
        _print_json(t.to_dict())
        return EXIT_OK
    print(f"{t.name} ({t.level} concept): {t.description}")
    print(f"notation: {t.notation}")
    print()
    print(t.tree.pretty())
    print()
    print("asserts:")
    for prop, holds in t.asserts.items():
        p = library.PROPERTIES[prop]
        print(f"  {prop:<24} {'holds' if holds else 'does not hold':<14} "
              f"[{p.unit}] {p.description}")
    silent = [k for k, v in library.PROPERTIES.items() if v.level == t.level and k not in t.asserts]
    if silent:
        print(f"  no claim: {', '.join(silent)}")
    if t.face_concepts:
        print("face concepts: " + ", ".join(f"{k} {v:g}" for k, v in t.face_concepts.items()))
    return EXIT_OK


def _cmd_classify(args) -> int:
    from bayes.engine import Engine, result_to_dict
    scans = [_load(path, args) for path in args.scans]   # bad files fail before any work
    engine = Engine(priors=args.priors, noise=args.noise_model)
    docs = []
    for path, scan in _progress(list(zip(args.scans, scans)), total=len(scans), desc="classify"):
        res = engine.classify(scan)
        doc = result_to_dict(res)
        doc["scan"] = str(path)
        docs.append(doc)
        if not args.json:
            _print_classification(doc)
    if args.json:
        _print_json({"scans": docs})
    return EXIT_OK


def _print_classification(doc: dict) -> None:
    """The readable table of one classified scan."""
    t = doc["timings_ms"]
    sup = doc["support"]
    print(f"{doc['scan']}: {len(doc['objects'])} object(s); support "
          + (f"n=({', '.join(f'{v:+.2f}' for v in sup['normal'])}) at {sup['offset_m']:.3f} m"
             if sup else "none")
          + (f"; noise {doc['noise_scale']:.2f}x the sensor model"
             if doc.get("noise_scale", 1.0) > 1.0 else "")
          + f"; perception {t['perception']:.0f} ms, concepts {t['concepts']:.1f} ms, "
            f"bayes {t['bayes']:.1f} ms")
    if not doc["objects"]:
        return
    print(f"  {'obj':>3}  {'concept':<9} {'P':>6}  {'runner-up':<16} {'logBF':>6}  "
          f"{'dimensions (m)':<20} wreath")
    for o in doc["objects"]:
        probs = sorted(o["probabilities"].items(), key=lambda kv: -kv[1])
        if o["concept"] == "unknown":      # nothing fits: show the best guess as runner-up
            p_txt, ru = "     -", probs[0]
        else:
            p_txt, ru = f"{o['probabilities'][o['concept']]:6.3f}", probs[1]
        dims = " x ".join(f"{d:.3f}" for d in o["dimensions_m"]) or "-"
        lbf = o.get("log_bayes_factor")
        print(f"  {o['id']:>3}  {o['concept']:<9} {p_txt}  {ru[0] + f' {ru[1]:.3f}':<16} "
              f"{(lbf if lbf is not None else float('inf')):6.1f}  {dims:<20} {o['wreath']}")
        for f in o["faces"]:
            fp = sorted(f["probabilities"].items(), key=lambda kv: -kv[1])
            sides = " ".join(f"{v:.3f}" for v in f["side_lengths_m"])
            angles = " ".join(f"{v:.0f}" for v in f["angles_deg"])
            print(f"       face {f['id']:<3} {f['concept']:<13} {fp[0][1]:.3f} "
                  f"({fp[1][0]} {fp[1][1]:.3f})  sides [{sides}] m  angles [{angles}] deg"
                  + ("" if f["complete"] else "  (incomplete)"))


def _cmd_update_priors(args) -> int:
    from concepts.library import OBJECT_CONCEPTS
    from perception.errors import NoObjectFound
    from bayes.engine import Engine
    from bayes.priors import DEFAULT_PRIORS, PriorStore, ScanEntry, entry_from_result, update_priors
    if args.label is not None and args.label not in OBJECT_CONCEPTS:
        raise ParameterError(f"--label must be one of {', '.join(OBJECT_CONCEPTS)}, "
                             f"got {args.label!r}")
    path = Path(args.priors) if args.priors else Path(DEFAULT_PRIORS)
    # refuse a corrupt or foreign store before any work; a missing one starts from the defaults
    store = PriorStore.load(path) if path.exists() else PriorStore.default()
    loader = globals().get("_load")
    if loader is None:  # until the IO helper lands: the same call it makes
        from perception import io as _io
        loader = lambda p, a: _io.load_scan(p, **_scan_kwargs(a))  # noqa: E731
    scans = [loader(p, args) for p in args.scans]   # bad files fail before any work
    engine = Engine(priors=store)   # classify with the store's posterior predictive
    entries, empty = [], []
    for scan_path, scan in _progress(list(zip(args.scans, scans)), total=len(scans),
                                     desc="update-priors"):
        if store.is_counted(scan.content_hash):   # no need to classify it again
            entries.append(ScanEntry(scan.content_hash, str(scan_path)))
            continue
        try:
            res = engine.classify(scan)
        except NoObjectFound:
            empty.append(str(scan_path))
            continue
        entries.append(entry_from_result(res, scan.content_hash, str(scan_path), label=args.label))
    report = update_priors(path, entries, label=args.label)
    print(f"priors store {report.path}" + (" (created from the defaults)" if report.created else ""))
    fmt = lambda d: ", ".join(f"{c} +{v:.3g}" for c, v in d.items()) or "nothing"  # noqa: E731
    for u in report.added:
        print(f"  added   {u.path}" + (f" [label {u.label}]" if u.label else " [posterior-weighted]")
              + f": {u.n_objects} object(s): {fmt(u.objects)}; {u.n_faces} face(s): {fmt(u.faces)}")
    for s in report.skipped:
        print(f"  skipped {s.path}: {s.reason}")
    for p in empty:
        print(f"  skipped {p}: no object found")
    for level in ("object", "face"):
        pred = report.store.predictive(level)
        print(f"  {level} priors now: " + ", ".join(f"{c} {v:.3f}" for c, v in pred.items()))
    return EXIT_OK


def _output_file(path: str, option: str, suffixes: tuple[str, ...]) -> Path:
    """Check an output path before the work that fills it (one-line ParameterError)."""
    out = Path(path)
    if out.is_dir():
        raise ParameterError(f"{option} {out}: is a directory; name the output file")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise ParameterError(f"{option} {out}: directory {out.parent} does not exist")
    if out.suffix.lower() not in suffixes:
        raise ParameterError(f"{option} {out}: the file name must end in "
                             f"{' or '.join(suffixes)}")
    return out


def _cmd_inspect(args) -> int:
    from bayes.compile import describe, pgmpy_marginals, to_dot
    from bayes.engine import Engine
    if args.out:
        _output_file(args.out, "--out", (".png",))
    if args.dot:
        _output_file(args.dot, "--dot", (".dot", ".gv"))
    scan = _load(args.scan, args)
    engine = Engine(priors=args.priors)
    res = engine.classify(scan)
    ids = [o.id for o in res.objects]
    if not ids:
        raise ParameterError(f"{args.scan}: no object found to inspect")
    if args.object not in ids:
        raise ParameterError(f"--object {args.object}: {args.scan} has objects {ids}")
    k = ids.index(args.object)
    net, obj = res.networks[k], res.objects[k]
    post = net.posterior()
    print(f"{args.scan}: object {obj.id} -> {obj.concept}"
          + (f" (MAP {obj.map_concept})" if obj.concept != obj.map_concept else ""))
    print(describe(net, post))
    model = net.to_pgmpy()
    model.check_model()
    pm = pgmpy_marginals(net)
    diff = max(float(abs(pm["O"] - post.object).max()),
               max((float(abs(pm[f"F{f.id}"] - post.faces[i]).max())
                    for i, f in enumerate(net.evidence.faces)), default=0.0))
    print(f"pgmpy DiscreteBayesianNetwork: {len(model.nodes())} nodes, {len(model.edges())} "
          f"edges, check_model ok; VariableElimination agrees to {diff:.1e}")
    if args.dot:
        text = to_dot(net, post)
        try:
            Path(args.dot).write_text(text)
        except OSError as err:
            raise ParameterError(f"--dot {args.dot}: cannot write ({err.strerror})") from None
        print(f"wrote {args.dot}")
    if args.out:
        from bayes.figures import draw_network
        try:
            draw_network(net, post, args.out)
        except OSError as err:
            raise ParameterError(f"--out {args.out}: cannot write ({err.strerror})") from None
        print(f"wrote {args.out}")
    return EXIT_OK


def _cmd_compile(args) -> int:
    """Compile (or load from numba's cache) every kernel on small synthetic scenes."""
    from perception.warmup import warm_up
    w = warm_up()
    print(f"{len(w.compiled)} kernels compiled or loaded from the cache in {w.seconds:.1f} s")
    if w.missed:
        print(f"not reached by the warm-up scenes (compiled on first use): {', '.join(w.missed)}")
    return EXIT_OK


def _cmd_calibrate(args) -> int:
    import time
    from bayes import noise as _noise
    if args.draws < 50:
        raise ParameterError(f"--draws must be >= 50, got {args.draws}")
    out = Path(args.out)
    if not out.parent.is_dir():
        raise ParameterError(f"--out {out}: directory {out.parent} does not exist")
    if out.is_dir():   # found out only after the fit otherwise
        raise ParameterError(f"--out {out}: is a directory; name the noise model's JSON file")
    if args.plots:     # likewise: a bad --plots must not fail after the model is written
        plots = Path(args.plots)
        if plots.exists() and not plots.is_dir():
            raise ParameterError(f"--plots {plots}: exists and is not a directory")
        try:
            plots.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ParameterError(f"--plots {plots}: cannot create directory "
                                 f"({err.strerror or err})") from None
    loader = globals().get("_load")
    if loader is None:  # until the IO helper lands: the same call it makes
        from perception import io as _io
        loader = lambda p, a: _io.load_scan(p, **_scan_kwargs(a))  # noqa: E731
    scans = [loader(p, args) for p in args.scans]   # bad files fail before any work
    from perception.pipeline import segment_scan
    parts = []
    for scan_path, scan in _progress(list(zip(args.scans, scans)), total=len(scans),
                                     desc="calibrate"):
        seg = segment_scan(scan)
        part = _noise.plane_residuals(seg, scan.points_m, seed=args.seed)
        parts.append(part)
        z = part.depth_m
        print(f"{scan_path}: {part.n_faces} planar face(s) (support: {part.n_support} points), "
              f"{z.size} points" + (f", depth {z.min():.2f}-{z.max():.2f} m" if z.size else ""))
    data = _noise.PlaneResiduals.concatenate(parts)
    n = data.depth_m.size
    if n < _noise.MIN_CALIBRATION_POINTS:
        raise ParameterError(f"the scans hold too few planar points to calibrate: {n} "
                             f"(need >= {_noise.MIN_CALIBRATION_POINTS}); give scans with "
                             f"larger planar faces or a visible support")
    t0 = time.perf_counter()
    fit = _noise.fit_noise(data.depth_m, data.residual_m, data.angle_rad, draws=args.draws,
                           seed=args.seed)
    secs = time.perf_counter() - t0
    print(f"PyMC fit of sigma_z(z) = a + b (z - {fit.z0_m})^2"
          + (" + c theta^2/(pi/2 - theta)^2/sqrt(z)" if fit.angle_term else "")
          + f" on {fit.n_used} of {fit.n_points} points, depth {fit.depth_range_m[0]:.2f}-"
            f"{fit.depth_range_m[1]:.2f} m ({fit.chains} chains x {fit.draws} draws, {secs:.1f} s)")
    print("ArviZ summary (mm; b in mm per m^2):")
    print(_noise.summary_text(fit))
    if fit.depth_range_m[1] - fit.depth_range_m[0] < 0.3:
        print("note: the scans span less than 0.3 m of depth, so a and b are weakly "
              "separated (see their sd); add scans at other distances")
    print(f"a = {fit.a_m * 1e3:.3f} mm, b = {fit.b_per_m * 1e3:.3f} mm/m^2"
          + (f", c = {fit.c_m * 1e3:.4f} mm" if fit.angle_term else
             " (angle term not fitted: too few oblique points)")
          + f"; sigma_z at 1 m = {fit.sigma_z(1.0) * 1e3:.2f} mm "
            f"(Kinect v1 default {_noise.KINECT_V1_NOISE.sigma_z(1.0) * 1e3:.2f} mm)")
    _noise.save_noise_model(out, fit, scans=[str(p) for p in args.scans])
    print(f"wrote {out}")
    if args.plots:
        for p in _noise.plot_noise(fit, args.plots, data.depth_m, data.residual_m,
                                   data.angle_rad):
            print(f"wrote {p}")
    return EXIT_OK


# ----------------------------------------------------------------------------- entry point
def main(argv: list[str] | None = None) -> int:
    """Run ``wreath``; returns the exit status (0 ok, 1 internal error, 2 bad input)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "command", None):
            parser.print_help()
            return EXIT_BAD_INPUT
        status = args.func(args)
        return EXIT_OK if status is None else int(status)
    except WreathError as err:
        print(f"wreath: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("wreath: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK
    except Exception as err:  # an internal error: say so in one line unless debugging
        if os.environ.get("WREATH_DEBUG"):
            raise
        msg = " ".join(f"{type(err).__name__}: {err}".split())
        print(f"wreath: internal error: {msg} (set WREATH_DEBUG=1 for a traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
