"""Accuracy and calibration of Wreath's concept probabilities on synthesized Kinect scenes.

Synthesizes ``--n`` random single-object scenes (``perception.synth.random_scene``
with seeds ``--seed .. --seed + n - 1``; camera distance uniform in 0.6-2.0 m,
random elevation, azimuth, yaw and sizes; Kinect v1 noise), runs the whole
engine (perception -> trees -> networks -> posteriors) and prints, overall and
by distance band:

* object accuracy and top-face accuracy (the object's top face -- a box's lid, a
  prism's parallelogram base, a cylinder's cap -- when at least 200 of its pixels
  are seen, else its planar face with most pixels; matched to a detected face by
  its normal), with confusion matrices;
* expected calibration error (10 equal-width bins of the MAP probability) and the
  multi-class Brier score;
* in the same run, a hard-threshold baseline on the same measurements (fixed
  tolerances, no probabilities).

The measurements of every object are saved (``--save``) so that
``--rescore FILE`` re-scores them in seconds (e.g. after changing the likelihood
models) without re-running perception.

Usage::

    .venv/bin/python bench/accuracy.py --n 300            # the full benchmark (~3-5 min)
    .venv/bin/python bench/accuracy.py --n 40             # a quick run
    .venv/bin/python bench/accuracy.py --rescore /tmp/acc.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bayes.compile import MANY, ONE, FaceEvidence, Leaf, ObjectEvidence, compile_evidence  # noqa: E402
from bayes.engine import Engine  # noqa: E402
from bayes.score import UNKNOWN, score_network  # noqa: E402
from concepts.library import FACE_CONCEPTS, OBJECT_CONCEPTS, ROLE_PROPERTIES  # noqa: E402
from concepts.build import quadrilateral_concept  # noqa: E402

BANDS = [(0.6, 1.0), (1.0, 1.5), (1.5, 2.0)]


# ----------------------------------------------------------------------------- data collection
def _leaf_rec(l: Leaf) -> dict:
    return {"prop": l.prop, "value": l.value, "sigma": l.sigma, "n": l.n, "unit": l.unit,
            "scale_m": l.scale_m}


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = abs(float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(min(1.0, c))))




def _segment(engine: Engine, sc, seed: int, d: float, cache: str | None):
    """Perception's segmentation of scene ``sc``, from the pickle cache ``cache``
    (a folder) when present there, else computed (and stored when ``cache`` is set).

    The cache lets changes of the concept and Bayes layers be measured on the same
    segmentations in seconds per scene; it is keyed by seed and distance only, so
    clear it after changing perception.  Each entry is a zlib-compressed pickle
    (level 1: ≈ 2.8 MB instead of ≈ 13 MB a scene — the label and normal images
    are mostly NaN or constant — for ≈ 40 ms more per scene read).
    """
    import pickle
    import zlib
    f = Path(cache) / f"seg_{seed}_{d:.6f}.pkl.z" if cache else None
    if f is not None and f.is_file():
        return pickle.loads(zlib.decompress(f.read_bytes()))
    from perception.pipeline import segment_scan
    seg = segment_scan(engine._scan(sc), engine.noise_, engine.perception_params_)
    if f is not None:
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_name(f.name + ".tmp")
        tmp.write_bytes(zlib.compress(pickle.dumps(seg, protocol=pickle.HIGHEST_PROTOCOL), 1))
        tmp.replace(f)
    return seg


def collect(n: int, seed: int, dist=(0.6, 2.0), progress=True,
            cache: str | None = None) -> list[dict]:
    """Run perception + concepts on ``n`` random scenes; return per-object records.

    ``cache``: a folder of pickled segmentations (see :func:`_segment`).
    """
    from perception import synth
    engine = Engine()
    engine._setup()
    rng = np.random.default_rng(seed)
    recs = []
    t0 = time.perf_counter()
    for i in range(n):
        d = float(rng.uniform(*dist))
        sc = synth.random_scene(seed + i, distance_m=d)
        truth = sc.truth["objects"][0]
        rec = {"seed": seed + i, "distance_m": d, "truth": truth["concept"],
               "kind": truth["kind"], "detected": False}
        planar = [f for f in truth["faces"] if f.get("concept") in FACE_CONCEPTS
                  and f.get("normal") is not None and f.get("pixels", 0) > 0]
        # the top face (a box's lid, a prism's parallelogram base, a cylinder's cap)
        # when it is seen, else the planar face with the most pixels
        named = [f for f in planar if f.get("name") == "top" and f["pixels"] >= 200]
        top = named[0] if named else (max(planar, key=lambda f: f["pixels"]) if planar else None)
        rec["top_face"] = top["concept"] if top else None
        rec["top_face_is_top"] = bool(named)
        try:
            seg = _segment(engine, sc, seed + i, d, cache)
            res = engine.classify_segmentation(seg)
        except Exception as err:  # a crash of a stage is a miss, reported
            rec["error"] = f"{type(err).__name__}: {err}"[:200]
            recs.append(rec)
            continue
        rec["timings_ms"] = res.timings_ms
        if res.objects:
            c = np.asarray(truth["centroid_m"], float)
            k = int(np.argmin([np.linalg.norm(np.asarray(o.centroid_m) - c) for o in res.objects]))
            o, net = res.objects[k], res.networks[k]
            if np.linalg.norm(np.asarray(o.centroid_m) - c) < 0.3:
                rec["detected"] = True
                rec["n_objects"] = len(res.objects)
                rec["object_leaves"] = [_leaf_rec(l) for l in net.evidence.leaves]
                rec["face_pairs"] = {k: [list(p) for p in v]
                                     for k, v in net.evidence.face_pairs.items()}
                # the faces' own leaves and those that weigh their roles (base or side)
                rec["faces"] = [{"id": f.id, "leaves": [_leaf_rec(l) for l in f.leaves] +
                                 [_leaf_rec(l) for j, l, _ in net.role_leaves if j == i]}
                                for i, f in enumerate(net.evidence.faces)]
                rec["face_normals"] = {str(f.id): list(f.normal) for f in o.faces}
                seg_obj = next((so for so in seg.objects if so.id == o.id), None)
                if seg_obj is not None:     # what perception gave (for studying failures)
                    rec["seg_faces"] = [
                        {"id": int(f.id), "n_points": int(len(f.points_m)),
                         "complete": bool(f.complete),
                         "corners": (int(len(f.outline.side_lengths_m))
                                     if f.outline is not None else None)}
                        for f in seg_obj.faces]
                    rec["seg_curved"] = [
                        {"n_points": int(len(c.points_m)),
                         "fit": ("cylinder" if c.cylinder is not None else
                                 "sphere" if c.sphere is not None else None)}
                        for c in seg_obj.curved]
                # every seen planar face of the truth (200+ pixels): the detected face
                # with most points within 15 deg of its normal gets its concept (for the
                # calibration of the face properties)
                rec["face_truth"] = {}
                npts = {int(f.id): int(len(f.points_m)) for f in
                        (seg_obj.faces if seg_obj is not None else ())}
                for tf in planar:
                    if tf["pixels"] < 200:
                        continue
                    near = [f for f in o.faces if _angle_deg(f.normal, tf["normal"]) < 15.0]
                    if near:
                        best = max(near, key=lambda f: npts.get(int(f.id), 0))
                        rec["face_truth"][str(int(best.id))] = tf["concept"]
                rec["top_face_id"] = None
                if top is not None and o.faces:
                    ang = [_angle_deg(f.normal, top["normal"]) for f in o.faces]
                    j = int(np.argmin(ang))
                    if ang[j] < 15.0:
                        rec["top_face_id"] = int(o.faces[j].id)
        recs.append(rec)
        if progress and (i + 1) % 10 == 0:
            el = time.perf_counter() - t0
            print(f"  {i + 1}/{n} scenes, {el:.0f} s", file=sys.stderr)
    return recs


# ----------------------------------------------------------------------------- scoring
def _evidence(rec: dict) -> ObjectEvidence:
    def leaves(prefix, items):
        out, seen = [], {}
        for it in items:
            k = seen.get(it["prop"], 0)
            seen[it["prop"]] = k + 1
            out.append(Leaf(f"{prefix}{it['prop']}_e{k}", it["prop"], it["value"], it["sigma"],
                            it["n"], it["unit"], it["scale_m"]))
        return tuple(out)
    faces = tuple(FaceEvidence(f["id"], leaves(f"F{f['id']}_", f["leaves"])) for f in rec["faces"])
    pairs = {k: tuple(tuple(p) for p in v) for k, v in rec.get("face_pairs", {}).items()}
    return ObjectEvidence(0, leaves("O_", rec["object_leaves"]), faces, face_pairs=pairs)


def score(recs: list[dict], engine: Engine) -> list[dict]:
    """Posteriors of every detected object and its top face."""
    out = []
    for rec in recs:
        r = {"distance_m": rec["distance_m"], "truth": rec["truth"], "top_face": rec["top_face"],
             "detected": rec["detected"]}
        if rec["detected"]:
            net = compile_evidence(_evidence(rec), engine.space_, engine.models_)
            sc = score_network(net, alpha=engine.alpha_, models=engine.models_)
            r["concept"] = sc.concept
            r["p"] = [sc.probabilities[c] for c in OBJECT_CONCEPTS]
            r["baseline"] = baseline_object(rec)
            fid = rec.get("top_face_id")
            if fid is not None:
                fs = next(f for f in sc.faces if f.id == fid)
                r["face_concept"] = fs.concept
                r["face_p"] = [fs.probabilities[c] for c in FACE_CONCEPTS]
                frec = next(f for f in rec["faces"] if f["id"] == fid)
                r["face_baseline"] = baseline_face({l["prop"]: l for l in frec["leaves"]})
        out.append(r)
    return out


# ----------------------------------------------------------------------------- baseline
#: Fixed tolerances of the hard-threshold baseline (what a hand-tuned system would use).
TOL = {"sides_equal_rel": 0.08, "angles_right": 5.0, "opposite_sides_equal_rel": 0.1,
       "opposite_sides_parallel": 6.0, "radius_constant": 0.05, "faces_congruent_rel": 0.1,
       "dihedral_right": 6.0, "planar": 0.3}


def baseline_face(m: dict) -> str:
    def val(k):
        return m[k]["value"] if k in m else None

    def rel(k):
        if k not in m:
            return None
        sc = m[k].get("scale_m") or 0.2
        return m[k]["value"] / sc
    rc, fc = val("radius_constant"), val("four_corners")
    if rc is not None and rc < TOL["radius_constant"] and (fc is None or fc > 0.5):
        return "circle"
    eq = rel("sides_equal")
    right = val("angles_right")
    opp = rel("opposite_sides_equal")
    par = val("opposite_sides_parallel")
    eq = eq is not None and eq < TOL["sides_equal_rel"]
    right = right is not None and right < TOL["angles_right"]
    opp = opp is not None and opp < TOL["opposite_sides_equal_rel"]
    par = par is not None and par < TOL["opposite_sides_parallel"]
    return quadrilateral_concept(eq, right, opp, par)


def baseline_object(rec: dict) -> str:
    m = {l["prop"]: l for l in rec["object_leaves"]}
    planar = m.get("planar", {}).get("value", 0.0)
    if planar > TOL["planar"]:
        c = m.get("cylinder_fit", {}).get("value", np.inf)
        s = m.get("sphere_fit", {}).get("value", np.inf)
        return "cylinder" if c < s else "sphere" if np.isfinite(s) else "cylinder"
    faces = [baseline_face({l["prop"]: l for l in f["leaves"]}) for f in rec["faces"]
             if f["leaves"]]
    dih = m.get("dihedral_right", {}).get("value")
    cong = m.get("faces_congruent")
    cong_ok = cong is not None and cong["value"] / (cong.get("scale_m") or 0.2) < TOL["faces_congruent_rel"]
    if any(f in ("rhombus", "rhomboid") for f in faces) or (dih is not None and dih > TOL["dihedral_right"]):
        return "prism"
    if faces and all(f == "square" for f in faces) and (cong is None or cong_ok):
        return "cube"
    return "box"


# ----------------------------------------------------------------------------- metrics
def _bin_index(conf: np.ndarray, bins: int) -> np.ndarray:
    """Index of each MAP probability's equal-width bin, 0..bins-1 (shared by
    :func:`ece` and :func:`ece_floor`, so the floor uses the ECE's own bins)."""
    edges = np.linspace(0, 1, bins + 1)
    return np.clip(np.digitize(conf, edges[1:-1]), 0, bins - 1)


def ece(conf: np.ndarray, correct: np.ndarray, bins: int = 10) -> float:
    """Expected calibration error with ``bins`` equal-width bins of the MAP probability."""
    if len(conf) == 0:
        return float("nan")
    idx = _bin_index(conf, bins)
    e = 0.0
    for b in range(bins):
        sel = idx == b
        if sel.any():
            e += sel.mean() * abs(conf[sel].mean() - correct[sel].mean())
    return float(e)


def ece_floor(conf: np.ndarray, bins: int = 10, draws: int = 2000,
              seed: int = 0) -> tuple[float, float]:
    """Sampling floor of :func:`ece`: what a perfectly calibrated predictor shows.

    Each MAP probability ``conf`` is right with exactly that probability
    (Bernoulli draws, ``draws`` times); with 50-100 objects a band the 10-bin ECE
    of such a predictor is 0.03-0.06, so a band's ECE is only evidence of
    miscalibration when it is well above this floor.

    Returns
    -------
    mean : float
        Mean ECE of the calibrated predictor (the floor).
    q90 : float
        Its 90th percentile (an observed ECE above it is miscalibrated at the 10 % level).
    """
    conf = np.asarray(conf, float)
    if len(conf) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    idx = _bin_index(conf, bins)
    hit = (rng.random((draws, len(conf))) < conf).astype(float)
    onehot = np.zeros((len(conf), bins))
    onehot[np.arange(len(conf)), idx] = 1.0
    gap = np.abs((conf @ onehot)[None, :] - hit @ onehot)      # |sum conf - sum hits| a bin
    e = gap.sum(axis=1) / len(conf)
    return float(e.mean()), float(np.quantile(e, 0.9))


def brier(p: np.ndarray, truth_idx: np.ndarray) -> float:
    if len(p) == 0:
        return float("nan")
    onehot = np.zeros_like(p)
    onehot[np.arange(len(p)), truth_idx] = 1
    return float(np.mean(np.sum((p - onehot) ** 2, axis=1)))


def confusion(truth: list, pred: list, labels: list) -> str:
    cols = labels + [c for c in sorted(set(pred)) if c not in labels]
    w = max(8, max(len(c) for c in cols) + 1)
    lines = ["truth \\ pred".ljust(14) + "".join(c[:w - 1].rjust(w) for c in cols)]
    for t in labels:
        if t not in truth:
            continue
        row = [sum(1 for a, b in zip(truth, pred) if a == t and b == c) for c in cols]
        lines.append(t.ljust(14) + "".join(str(v).rjust(w) for v in row))
    return "\n".join(lines)


def report(scored: list[dict], title: str = "") -> dict:
    out = {}
    print(f"\n=== {title} ({len(scored)} scenes) ===")
    rows = []
    for name, lo, hi in [("all", 0.6, 2.0)] + [(f"{a:.1f}-{b:.1f} m", a, b) for a, b in BANDS]:
        sel = [r for r in scored if lo <= r["distance_m"] < hi + 1e-9]
        det = [r for r in sel if r["detected"]]
        acc_o = np.mean([r["detected"] and r["concept"] == r["truth"] for r in sel]) if sel else np.nan
        acc_det = np.mean([r["concept"] == r["truth"] for r in det]) if det else np.nan
        base_o = np.mean([r["detected"] and r["baseline"] == r["truth"] for r in sel]) if sel else np.nan
        P = np.array([r["p"] for r in det]) if det else np.zeros((0, len(OBJECT_CONCEPTS)))
        ti = np.array([OBJECT_CONCEPTS.index(r["truth"]) for r in det], int)
        conf = P.max(axis=1) if len(P) else np.zeros(0)
        corr = (P.argmax(axis=1) == ti).astype(float) if len(P) else np.zeros(0)
        fsel = [r for r in sel if r.get("face_p") is not None]
        acc_f = np.mean([r["face_concept"] == r["top_face"] for r in fsel]) if fsel else np.nan
        base_f = np.mean([r["face_baseline"] == r["top_face"] for r in fsel]) if fsel else np.nan
        FP = np.array([r["face_p"] for r in fsel]) if fsel else np.zeros((0, len(FACE_CONCEPTS)))
        fti = np.array([FACE_CONCEPTS.index(r["top_face"]) for r in fsel], int)
        fconf = FP.max(axis=1) if len(FP) else np.zeros(0)
        fcorr = (FP.argmax(axis=1) == fti).astype(float) if len(FP) else np.zeros(0)
        m = {"n": len(sel), "detected": len(det), "object_acc": acc_o, "object_acc_detected": acc_det,
             "object_baseline_acc": base_o, "object_ece": ece(conf, corr),
             "object_brier": brier(P, ti), "faces": len(fsel), "face_acc": acc_f,
             "face_baseline_acc": base_f, "face_ece": ece(fconf, fcorr), "face_brier": brier(FP, fti),
             "unknown": sum(r["concept"] == UNKNOWN for r in det)}
        m["object_ece_floor"], m["object_ece_q90"] = ece_floor(conf)
        m["face_ece_floor"], m["face_ece_q90"] = ece_floor(fconf)
        out[name] = m
        rows.append((name, m))
    hdr = (f"{'band':<10} {'n':>4} {'det':>4} {'obj acc':>8} {'(det)':>6} {'base':>6} {'ECE':>6} "
           f"{'Brier':>6} {'unk':>4} | {'faces':>5} {'face acc':>8} {'base':>6} {'ECE':>6} {'Brier':>6}")
    print(hdr)
    for name, m in rows:
        print(f"{name:<10} {m['n']:>4} {m['detected']:>4} {m['object_acc']:8.3f} "
              f"{m['object_acc_detected']:6.3f} {m['object_baseline_acc']:6.3f} {m['object_ece']:6.3f} "
              f"{m['object_brier']:6.3f} {m['unknown']:>4} | {m['faces']:>5} {m['face_acc']:8.3f} "
              f"{m['face_baseline_acc']:6.3f} {m['face_ece']:6.3f} {m['face_brier']:6.3f}")
    print("\nECE against its sampling floor (what a perfectly calibrated predictor with the "
          "same MAP probabilities shows: mean, 90th percentile):")
    print(f"{'band':<10} {'obj ECE':>8} {'floor':>6} {'q90':>6} | {'face ECE':>8} {'floor':>6} {'q90':>6}")
    for name, m in rows:
        print(f"{name:<10} {m['object_ece']:8.3f} {m['object_ece_floor']:6.3f} "
              f"{m['object_ece_q90']:6.3f} | {m['face_ece']:8.3f} {m['face_ece_floor']:6.3f} "
              f"{m['face_ece_q90']:6.3f}")
    det = [r for r in scored if r["detected"]]
    print("\nobject confusion (Wreath):")
    print(confusion([r["truth"] for r in det], [r["concept"] for r in det], list(OBJECT_CONCEPTS)))
    print("\nobject confusion (hard-threshold baseline):")
    print(confusion([r["truth"] for r in det], [r["baseline"] for r in det], list(OBJECT_CONCEPTS)))
    fs = [r for r in scored if r.get("face_p") is not None]
    print("\ntop-face confusion (Wreath):")
    print(confusion([r["top_face"] for r in fs], [r["face_concept"] for r in fs], list(FACE_CONCEPTS)))
    print("\ntop-face confusion (hard-threshold baseline):")
    print(confusion([r["top_face"] for r in fs], [r["face_baseline"] for r in fs], list(FACE_CONCEPTS)))
    return out


#: Largest noise scale a calibration may set: beyond it a property would stop
#: telling concepts apart (its residuals are then a perception problem to fix).
SIGMA_SCALE_CAP = 6.0
#: ``planar``'s "holds" residuals are segmentation failures (curved labels on
#: boxes), not noise: its width stays the builder's.
NOT_CALIBRATED = ("planar",)


def _fit_holds_mixture(prop: str, items: list) -> tuple[float, float]:
    """ML ``(sigma_scale, outlier_weight)`` of property ``prop``'s "holds" likelihood
    (:meth:`bayes.likelihood.PropertyModel.log_holds`) for ``(value, sigma, scale_m)``
    measurements where the property holds; grid k in [1, 6], weight in [0.01, 0.5].
    A real camera's systematic error (``PropertyModel.systematic``) is left out."""
    from dataclasses import replace
    from bayes.likelihood import property_model
    v, sg, sc = (np.array(x, float) for x in zip(*items))
    base = property_model(prop)
    best, arg = -np.inf, (1.0, 0.01)
    for kk in np.round(np.exp(np.linspace(0.0, np.log(SIGMA_SCALE_CAP), 25)), 2):
        for eta in (0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.18, 0.25, 0.35, 0.5):
            # synthesized scenes have exact intrinsics: the random part only
            m = replace(base, sigma_scale=float(kk), outlier_weight=eta, weight=1.0,
                        systematic=0.0)
            ll = float(np.sum(m.log_holds(v, sg, sc)))
            if ll > best:
                best, arg = ll, (float(kk), eta)
    return arg


def calibration_table(recs: list[dict]) -> dict:
    """Quantiles of z = value / sigma of each property where the truth says it holds
    (object properties of every detected object; face properties of every detected face
    matched to a seen face of the truth, see :func:`collect`)."""
    from concepts.library import template
    zs: dict = {}
    held: dict = {}      # property -> [(value, sigma, scale_m)] where it holds

    def keep(l):
        zs.setdefault(l["prop"], []).append(l["value"] / l["sigma"])
        held.setdefault(l["prop"], []).append((l["value"], l["sigma"], l.get("scale_m") or 0.2))
    for rec in recs:
        if not rec["detected"]:
            continue
        ot = template(rec["truth"]).asserts
        for l in rec["object_leaves"]:
            if ot.get(l["prop"]) is True and l["sigma"] > 0:
                keep(l)
        # the faces matched to a seen face of the truth (older records: the top face)
        named = rec.get("face_truth")
        if named is None:
            fid = rec.get("top_face_id")
            named = {} if fid is None or rec["top_face"] is None else {str(fid): rec["top_face"]}
        for f in rec["faces"]:
            concept = named.get(str(f["id"]))
            if concept is None:
                continue
            ft = template(concept).asserts
            # a face's role: every face of a box or cube, and a prism's parallelogram
            # base, is perpendicular to its adjacent faces
            base_like = rec["truth"] in ("box", "cube") or (
                concept in template(rec["truth"]).face_roles.get("base", {}))
            for l in f["leaves"]:
                if l["sigma"] > 0 and (ft.get(l["prop"]) is True or
                                       (l["prop"] in ROLE_PROPERTIES and base_like)):
                    keep(l)
    print("\nz = fit error / sigma where the property holds (half-normal: RMS 1, median 0.67, "
          "q95 1.96):")
    print(f"{'property':<26}{'n':>5}{'RMS':>8}{'median':>8}{'q90':>8}{'q95':>8}{'max':>8}"
          f"{'k':>7}{'gross':>7}")
    suggest = {}
    for k, v in sorted(zs.items()):
        v = np.asarray(v)
        # k and the gross-error rate: maximum likelihood of the "holds" mixture
        # (half-normal k sigma, gross errors distributed like deviations) on a grid
        kk, gross = _fit_holds_mixture(k, held[k])
        if k not in NOT_CALIBRATED:
            suggest[k] = {"sigma_scale": round(kk, 2), "outlier_weight": round(gross, 3)}
        print(f"{k:<26}{len(v):>5}{np.sqrt(np.mean(v ** 2)):8.2f}{np.median(v):8.2f}"
              f"{np.quantile(v, 0.9):8.2f}{np.quantile(v, 0.95):8.2f}{v.max():8.2f}"
              f"{kk:7.2f}{gross:7.3f}")
    # how many planar faces perception shows of each object concept (the network's
    # face-count node), Dirichlet(1) smoothed
    counts = {c: np.ones(5) for c in OBJECT_CONCEPTS}
    for rec in recs:
        if rec["detected"]:
            counts[rec["truth"]][min(len(rec["faces"]), 4)] += 1
    face_count = {c: (v / v.sum()).round(4).tolist() for c, v in counts.items()}
    print("\nP(planar faces seen = 0, 1, 2, 3, >=4 | concept):")
    for c, v in face_count.items():
        print(f"  {c:<10}" + "".join(f"{x:7.3f}" for x in v))
    suggest["__face_count__"] = face_count
    # how often each object property that a concept's template makes no claim about
    # holds in its views: the mixing weight of the property's holds / not-holds
    # likelihoods (with the noise scales fitted above), by EM, Beta(1, 1) smoothed
    from bayes.likelihood import with_overrides
    from concepts.library import OBJECT_PROPERTIES
    models = with_overrides({k: v for k, v in suggest.items() if not k.startswith("__")})
    rates: dict = {}
    print("\nP(property holds | concept) where the template makes no claim (EM):")
    for c in OBJECT_CONCEPTS:
        claims = template(c).asserts
        for k in OBJECT_PROPERTIES:
            if k in claims:
                continue
            leaves = [l for rec in recs if rec["detected"] and rec["truth"] == c
                      for l in rec["object_leaves"] if l["prop"] == k and l["sigma"] > 0]
            # all views, those where the property compares three or more faces (n > 1
            # pairs: a prism's dihedrals are right only when two faces show) and two
            for key, sel in ((k, leaves), (k + MANY, [l for l in leaves if l["n"] > 1]),
                             (k + ONE, [l for l in leaves if l["n"] == 1])):
                if len(sel) < 5 or (key != k and len(sel) == len(leaves)):
                    continue
                v, sg, sc = (np.array(x, float) for x in zip(
                    *[(l["value"], l["sigma"], l.get("scale_m") or 0.2) for l in sel]))
                ll = models[k].log_likelihood(v, sg, sc)
                lr = np.exp(np.clip(ll[:, 0] - ll[:, 1], -50, 50))
                pi = 0.5
                for _ in range(200):
                    resp = pi * lr / (pi * lr + 1.0 - pi)
                    pi = (resp.sum() + 1.0) / (len(resp) + 2.0)
                rates.setdefault(c, {})[key] = round(float(pi), 3)
                print(f"  {c:<10}{key:<24} n {len(sel):>3}  P(holds) {pi:.3f}")
    suggest["__holds_rates__"] = rates
    print("\nsuggested likelihood overrides, Engine(params={'likelihood': ...}):")
    print(json.dumps({k: v for k, v in suggest.items() if not k.startswith("__")}))
    return suggest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=300, help="number of scenes (default 300)")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--save", metavar="JSON", help="save the per-object measurements")
    ap.add_argument("--rescore", metavar="JSON", help="re-score saved measurements")
    ap.add_argument("--calibrate", action="store_true",
                    help="print the z = error / sigma quantiles of properties that hold")
    ap.add_argument("--json", metavar="PATH", help="write the metrics as JSON")
    ap.add_argument("--seg-cache", metavar="DIR",
                    help="cache perception's segmentations in DIR (zlib-compressed pickles, "
                         "≈ 2.8 MB a scene, keyed by seed and distance; clear it after "
                         "changing perception)")
    ap.add_argument("--write-calibration", metavar="JSON",
                    help="fit the likelihood noise scales to these scenes and write them "
                         "(bayes/data/likelihood.json is what the engine loads)")
    ap.add_argument("--store-priors", action="store_true",
                    help="score with the default priors store instead of the benchmark's "
                         "uniform object prior")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    t0 = time.perf_counter()
    if args.rescore:
        recs = json.loads(Path(args.rescore).read_text())
    else:
        recs = collect(args.n, args.seed, cache=args.seg_cache)
        if args.save:
            Path(args.save).write_text(json.dumps(recs))
    t1 = time.perf_counter()
    # the scenes draw the five kinds uniformly: score them with that prior (the
    # default store's prior describes a household, not this benchmark)
    engine = Engine() if args.store_priors else \
        Engine(priors={"object": {c: 1.0 for c in OBJECT_CONCEPTS}})
    scored = score(recs, engine)
    errors = [r for r in recs if "error" in r]
    print(f"bench/accuracy.py: {len(recs)} scenes (seeds {recs[0]['seed']}..{recs[-1]['seed']}), "
          f"distances 0.6-2.0 m, Kinect v1 noise; collect {t1 - t0:.0f} s, "
          f"score {time.perf_counter() - t1:.1f} s; {len(errors)} pipeline errors")
    for r in errors[:5]:
        print(f"  seed {r['seed']}: {r['error']}")
    metrics = report(scored, "Wreath vs hard-threshold baseline")
    if args.calibrate or args.write_calibration:
        suggest = calibration_table(recs)
        if args.write_calibration:
            from bayes.likelihood import calibration_document
            from perception.io import write_json
            seeds = f"seeds {recs[0]['seed']}..{recs[-1]['seed']}"
            fc = suggest.pop("__face_count__")
            hr = suggest.pop("__holds_rates__")
            write_json(args.write_calibration, calibration_document(
                suggest, f"bench/accuracy.py, {len(recs)} synthesized scenes, {seeds}", fc, hr))
            print(f"wrote {args.write_calibration}")
    if args.json:
        Path(args.json).write_text(json.dumps(metrics, indent=2, default=float))
    print(f"\nreproduce: .venv/bin/python bench/accuracy.py --n {len(recs)} "
          f"--seed {recs[0]['seed']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
