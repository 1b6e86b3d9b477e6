"""Noise calibration with PyMC: recovery of a, b (and c), the noise.json round trip, bad files, plots."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from bayes import noise as N
from perception.errors import ParameterError, PriorStoreError
from perception.sensor import KINECT_V1_NOISE, SensorNoise

A_TRUE, B_TRUE, C_TRUE = 0.0012, 0.0019, 0.0001


def _synthetic(n=5000, seed=1, angles=False):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.5, 3.0, n)
    th = np.deg2rad(rng.uniform(0.0, 80.0, n)) if angles else None
    sigma = KINECT_V1_NOISE.sigma_z(z, 0.0 if th is None else th)
    return z, rng.normal(0.0, sigma), th


@pytest.fixture(scope="module")
def fitted():
    z, r, _ = _synthetic()
    t0 = time.perf_counter()
    fit = N.fit_noise(z, r, draws=300, seed=0)
    return fit, time.perf_counter() - t0, z, r


def test_fit_recovers_a_and_b_within_20_percent_in_under_a_minute(fitted):
    fit, seconds, _, _ = fitted
    assert seconds < 60.0
    assert fit.a_m == pytest.approx(A_TRUE, rel=0.2)
    assert fit.b_per_m == pytest.approx(B_TRUE, rel=0.2)
    assert fit.c_m is None and not fit.angle_term          # no angles given
    for name in ("a_m", "b_per_m"):
        s = fit.summary[name]
        assert s["hdi_3%"] < s["mean"] < s["hdi_97%"] and s["sd"] > 0
        assert s["r_hat"] is not None and s["r_hat"] < 1.05
        assert s["ess_bulk"] > 100
    assert fit.n_points == fit.n_used == 5000 and fit.chains == 2
    assert 0.5 <= fit.depth_range_m[0] < fit.depth_range_m[1] <= 3.0


def test_fit_distinguishes_a_noisier_sensor():
    """Twice the noise gives twice a and b: the fit follows the data, not its priors."""
    z, r, _ = _synthetic(n=3000, seed=2)
    fit = N.fit_noise(z, 2.0 * r, draws=200, seed=1)
    assert fit.a_m == pytest.approx(2 * A_TRUE, rel=0.2)
    assert fit.b_per_m == pytest.approx(2 * B_TRUE, rel=0.2)


def test_fit_with_oblique_points_fits_the_angle_term():
    z, r, th = _synthetic(n=5000, seed=3, angles=True)
    assert N.angle_term_supported(z, th)
    fit = N.fit_noise(z, r, th, draws=300, seed=0)
    assert fit.angle_term
    assert fit.a_m == pytest.approx(A_TRUE, rel=0.2)
    assert fit.b_per_m == pytest.approx(B_TRUE, rel=0.2)
    assert fit.c_m == pytest.approx(C_TRUE, rel=0.35)
    assert fit.angle_range_deg[1] <= 80.0 + 1e-9


def test_angle_term_needs_oblique_points():
    rng = np.random.default_rng(0)
    z = rng.uniform(0.5, 3.0, 5000)
    assert not N.angle_term_supported(z, None)
    assert not N.angle_term_supported(z, np.deg2rad(rng.uniform(0, 40, 5000)))  # all near-frontal
    assert N.angle_term_supported(z, np.deg2rad(rng.uniform(0, 80, 5000)))


def test_same_seed_same_fit():
    z, r, _ = _synthetic(n=1000, seed=6)
    one = N.fit_noise(z, r, draws=100, tune=100, chains=1, seed=3)
    two = N.fit_noise(z, r, draws=100, tune=100, chains=1, seed=3)
    other = N.fit_noise(z, r, draws=100, tune=100, chains=1, seed=4)
    assert one.a_m == two.a_m and one.b_per_m == two.b_per_m
    assert other.a_m != one.a_m


def test_subsample_is_seeded_and_bounded():
    z, r, _ = _synthetic(n=3000, seed=4)
    fit = N.fit_noise(z, r, draws=100, seed=5, max_points=1000, chains=1)
    assert fit.n_points == 3000 and fit.n_used == 1000
    assert fit.b_per_m == pytest.approx(B_TRUE, rel=0.3)


@pytest.mark.parametrize("kwargs, match", [
    (dict(depths_m=np.ones(10), residuals_m=np.zeros(10)), "too few"),
    (dict(depths_m=np.ones(500), residuals_m=np.zeros(400)), "same length"),
    (dict(depths_m=np.ones(500), residuals_m=np.zeros(500), angles_rad=np.ones(3)), "angles_rad"),
    (dict(depths_m=np.ones(500), residuals_m=np.zeros(500), angles_rad=np.full(500, 2.0)), "pi/2"),
    (dict(depths_m=np.ones(500), residuals_m=np.zeros(500), draws=3), "draws"),
    (dict(depths_m=np.ones(500), residuals_m=np.zeros(500), angle_term=True), "angles_rad"),
    (dict(depths_m=np.full(500, np.nan), residuals_m=np.zeros(500)), "too few"),
])
def test_bad_inputs_are_parameter_errors(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        N.fit_noise(**kwargs)


def test_noise_model_round_trip(fitted, tmp_path):
    fit, _, _, _ = fitted
    path = tmp_path / "noise.json"
    doc = N.save_noise_model(path, fit, scans=["a.png", "b.png"])
    assert json.loads(path.read_text()) == doc
    assert doc["format"] == "wreath-noise" and doc["version"] == 1
    assert set(doc["parameters"]) == {"a_m", "b_per_m"}
    for k in ("mean", "sd", "hdi_3%", "hdi_97%", "r_hat", "ess_bulk", "ess_tail"):
        assert k in doc["parameters"]["a_m"]
    assert doc["data"]["scans"] == ["a.png", "b.png"]
    noise = N.load_noise_model(path)
    assert isinstance(noise, SensorNoise)
    assert noise.a_m == pytest.approx(fit.a_m) and noise.b_per_m == pytest.approx(fit.b_per_m)
    assert noise.c_m == KINECT_V1_NOISE.c_m                  # not calibrated: published value
    assert noise.lateral_px == KINECT_V1_NOISE.lateral_px
    assert noise == fit.noise()
    assert noise.sigma_z(2.0) == pytest.approx(fit.sigma_z(2.0))


@pytest.mark.parametrize("content, match", [
    ("{not json", "JSON"),
    ('{"format": "wreath-priors", "version": 1}', "not a Wreath noise model"),
    ('[1, 2]', "not a Wreath noise model"),
    ('{"format": "wreath-noise", "version": 7, "parameters": {}}', "version 7"),
    ('{"format": "wreath-noise", "version": 1, "parameters": {"a_m": {"mean": 0.001}}}', "b_per_m"),
    ('{"format": "wreath-noise", "version": 1, "parameters": '
     '{"a_m": {"mean": -1}, "b_per_m": {"mean": 0.001}}}', "a_m"),
    # regression: an absurd b made every plane look like noise (classify found no object)
    ('{"format": "wreath-noise", "version": 1, "parameters": '
     '{"a_m": {"mean": 0.001}, "b_per_m": {"mean": 1000000.0}}}', "b_per_m.mean .* implausible"),
    ('{"format": "wreath-noise", "version": 1, "z0_m": true, "parameters": '
     '{"a_m": {"mean": 0.001}, "b_per_m": {"mean": 0.002}}}', "z0_m"),
])
def test_bad_noise_files_are_prior_store_errors(tmp_path, content, match):
    path = tmp_path / "noise.json"
    path.write_text(content)
    with pytest.raises(PriorStoreError, match=match) as e:
        N.load_noise_model(path)
    assert str(path) in str(e.value)
    with pytest.raises(PriorStoreError, match="no such file"):
        N.load_noise_model(tmp_path / "absent.json")
    with pytest.raises(PriorStoreError, match="is a directory"):
        N.load_noise_model(tmp_path)


def test_summary_and_plots(fitted, tmp_path):
    fit, _, z, r = fitted
    text = N.summary_text(fit)
    assert "a_mm" in text and "b_mm" in text and "r_hat" in text
    paths = N.plot_noise(fit, tmp_path / "plots", z, r)
    assert [p.name for p in paths] == ["noise_trace.png", "noise_posterior.png", "noise_sigma_z.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


def test_importing_noise_does_not_import_pymc():
    code = ("import sys, bayes.noise, bayes.priors; "
            "print([m for m in ('pymc', 'arviz', 'pytensor', 'matplotlib') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# ----------------------------------------------------------------------------- residuals of planar faces
def _truth_segmentation(sc):
    """The synthesizer's ground-truth segmentation as perception result types."""
    from perception.features import Face, ObjectSegment, Plane, Segmentation
    cloud = sc.cloud()
    flat = cloud.reshape(-1, 3)
    fid, ok = sc.face_ids.ravel(), np.isfinite(sc.depth_m.ravel())
    objects = []
    for o in sc.truth["objects"]:
        faces = []
        for f in o["faces"]:
            pix = np.flatnonzero((fid == f["id"]) & ok)
            if len(pix):
                plane = Plane(np.array(f["normal"]), f["offset_m"], flat[pix].mean(0), len(pix), 0.0)
                faces.append(Face(f["id"], plane, flat[pix], pix, None, True))
        objects.append(ObjectSegment(o["id"], tuple(faces), (), (), np.array(o["centroid_m"])))
    s = sc.truth["support"]
    support = Plane(np.array(s["normal"]), s["offset_m"], np.zeros(3), 0, 0.0)
    return Segmentation(support, tuple(objects), sc.depth_m.shape), cloud


_AXIAL_ONLY = SensorNoise(a_m=0.002, b_per_m=0.003, disparity_step_px=0.0, lateral_px=0.0,
                          lateral_angle_px=0.0)


@pytest.fixture(scope="module")
def synth_residuals():
    from perception.synth import SynthObject, render_scene
    parts = []
    for i, d in enumerate((0.8, 1.6, 2.4)):
        sc = render_scene([SynthObject("box", (0.4, 0.3, 0.25))], distance_m=d,
                          noise=_AXIAL_ONLY, seed=i)
        seg, cloud = _truth_segmentation(sc)
        parts.append(N.plane_residuals(seg, cloud, seed=i))
    return parts


def test_plane_residuals_are_axial_and_match_the_noise_model(synth_residuals):
    for part in synth_residuals:
        assert part.n_faces >= 3 and part.n_support > 1000     # box faces + the table
        z, r, th = part.depth_m, part.residual_m, part.angle_rad
        assert z.size == r.size == th.size and np.all(th <= np.deg2rad(80) + 1e-9)
        for lo in np.arange(0.5, 3.5, 0.5):
            m = (z >= lo) & (z < lo + 0.5)
            if m.sum() < 2000:
                continue
            want = np.sqrt(np.mean(_AXIAL_ONLY.sigma_z(z[m], th[m]) ** 2))
            assert np.std(r[m]) == pytest.approx(want, rel=0.05)   # depth error, not distance
    both = N.PlaneResiduals.concatenate(synth_residuals)
    assert both.depth_m.size == sum(p.depth_m.size for p in synth_residuals)


def test_calibration_on_planes_recovers_the_rendering_noise(synth_residuals):
    data = N.PlaneResiduals.concatenate(synth_residuals)
    fit = N.fit_noise(data.depth_m, data.residual_m, data.angle_rad, draws=200, seed=0,
                      max_points=8000)
    assert fit.a_m == pytest.approx(_AXIAL_ONLY.a_m, rel=0.2)
    assert fit.b_per_m == pytest.approx(_AXIAL_ONLY.b_per_m, rel=0.2)


def test_plane_residuals_without_support_points_use_the_faces_only(synth_residuals):
    from perception.synth import SynthObject, render_scene
    sc = render_scene([SynthObject("cube", (0.25,))], distance_m=1.0, noise=_AXIAL_ONLY, seed=3)
    seg, _ = _truth_segmentation(sc)
    part = N.plane_residuals(seg)
    assert part.n_support == 0 and part.n_faces >= 2 and part.depth_m.size > 1000


# ----------------------------------------------------------------------------- wreath calibrate
def test_cli_calibrate_fits_writes_and_plots(tmp_path, capsys):
    from bayes.cli import main
    from perception.io import save_depth_png
    from perception.synth import SynthObject, render_scene
    scans = []
    for i, d in enumerate((0.8, 2.0)):
        sc = render_scene([SynthObject("box", (0.4, 0.3, 0.2))], distance_m=d, seed=i)
        p = tmp_path / f"box{i}.png"
        save_depth_png(p, sc.depth_m, sc.intrinsics)
        scans.append(str(p))
    out = tmp_path / "noise.json"
    status = main(["calibrate", *scans, "--out", str(out), "--plots", str(tmp_path / "plots"),
                   "--draws", "100"])
    cap = capsys.readouterr()
    assert status == 0, cap.err
    assert "a_mm" in cap.out and "r_hat" in cap.out and f"wrote {out}" in cap.out
    noise = N.load_noise_model(out)
    # Kinect-like synthetic noise (plus quantisation and lateral jitter): the right magnitude
    assert 0.5e-3 < noise.a_m < 5e-3 and 0.5e-3 < noise.b_per_m < 10e-3
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "noise_posterior.png", "noise_sigma_z.png", "noise_trace.png"]
    doc = json.loads(out.read_text())
    assert doc["data"]["scans"] == scans and doc["data"]["n_points"] >= N.MIN_CALIBRATION_POINTS


def test_cli_calibrate_refuses_scans_with_too_few_planar_points(tmp_path, capsys):
    from bayes.cli import main
    from perception.camera import KINECT_V1
    from perception.io import save_depth_png
    depth = np.full((480, 640), np.nan, np.float32)
    depth[200:206, 300:306] = 1.0          # a 6 x 6 px patch: nothing to calibrate on
    p = tmp_path / "tiny.png"
    save_depth_png(p, depth, KINECT_V1)
    status = main(["calibrate", str(p), "--out", str(tmp_path / "noise.json")])
    err = capsys.readouterr().err
    assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "noise.json").exists()


@pytest.mark.parametrize("argv, match", [
    (["--draws", "10"], "--draws"),
    (["--out", "/no/such/dir/noise.json"], "does not exist"),
    (["--out", "/"], "is a directory"),      # was refused only after a 30 s PyMC fit
    (["--plots", "/proc/no/plots"], "--plots"),  # was refused after noise.json was written
])
def test_cli_calibrate_bad_options(tmp_path, capsys, argv, match):
    from bayes.cli import main
    status = main(["calibrate", "x.png", *argv])
    err = capsys.readouterr().err
    assert status == 2 and match in err


def test_patch_planes_keep_unflatness_out_of_the_noise():
    """A 1.5 m floor with a 6 mm low-frequency wave: patch planes see the 2 mm noise, one plane does not."""
    from perception.features import Face, ObjectSegment, Plane, Segmentation
    rng = np.random.default_rng(7)
    x, y = rng.uniform(-0.75, 0.75, (2, 40000))
    z_true = 1.5 + 0.3 * y + 0.006 * np.sin(2 * np.pi * x / 1.0)
    z = z_true + rng.normal(0.0, 0.002, x.size)
    pts = np.stack([x * z / 1.5, y * z / 1.5, z], axis=1)  # rays through the true surface
    face = Face(0, Plane(np.array([0.0, 0.3, -1.0]) / np.hypot(0.3, 1.0), 0.0, pts.mean(0),
                         len(pts), 0.0), pts, None, None, True)
    seg = Segmentation(None, (ObjectSegment(0, (face,), (), (), pts.mean(0)),))
    patched = N.plane_residuals(seg, patch_m=0.1)
    single = N.plane_residuals(seg, patch_m=None)
    assert np.std(patched.residual_m) == pytest.approx(0.002, rel=0.1)
    assert np.std(single.residual_m) > 0.003


def test_plane_residuals_of_a_real_kinect_frame_have_kinect_size():
    """Real OpenNI frame (box on a carpet): residuals near 1 m are Kinect-sized (1-4 mm RMS)."""
    from pathlib import Path
    real = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
    frame = real / "pcl" / "grabber_sequences" / "derived_png" / \
        "frame_20121214T142255.814212_depth.png"
    if not frame.is_file():
        pytest.skip(f"real scans not found at {real}")
    from perception.io import load_scan
    from perception.pipeline import segment_scan
    scan = load_scan(frame, intrinsics="525,525,320,240")
    part = N.plane_residuals(segment_scan(scan), scan.points_m)
    assert part.n_faces >= 2 and part.depth_m.size >= N.MIN_CALIBRATION_POINTS
    near = (part.depth_m > 0.8) & (part.depth_m < 1.2) & (part.angle_rad < np.deg2rad(45))
    assert near.sum() > 1000
    rms = float(np.sqrt(np.mean(part.residual_m[near] ** 2)))
    assert 1e-3 < rms < 4e-3
