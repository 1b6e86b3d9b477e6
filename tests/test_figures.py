"""`wreath figures` and perception.figures.write_figures."""
import numpy as np
import pytest

from bayes.cli import main
from perception.errors import ParameterError


def _png_size(path):
    from matplotlib.image import imread
    img = imread(path)
    return img.shape[1], img.shape[0], img


IMAGE_FIGURES = {"depth.png", "normals.png", "clusters.png", "edges.png", "edges_clustered.png",
                 "segments.png", "lines.png", "translations.png"}


def test_wreath_figures_on_a_synthesized_scan(synth_box_png, tmp_path, capsys):
    out = tmp_path / "figs"
    status = main(["figures", str(synth_box_png / "box.png"), "--out", str(out)])
    assert status == 0
    printed = capsys.readouterr().out.split()
    names = {p.rsplit("/", 1)[-1] for p in printed}
    assert IMAGE_FIGURES <= names
    faces = sorted(n for n in names if n.startswith("face_o"))
    assert len(faces) >= 2                      # a box seen from above shows 2-3 faces
    for name in IMAGE_FIGURES:
        w, h, img = _png_size(out / name)
        assert (w, h) == (640, 480), name
        assert (out / name).stat().st_size > 2000
        assert img[..., :3].std() > 0.01, f"{name} is blank"
    for name in faces:
        w, h, img = _png_size(out / name)
        assert (w, h) == (1100, 480)
        assert img[..., :3].std() > 0.01


def test_figures_of_a_cloud_without_image(tmp_path, synth_cube_clean):
    from perception.features import Segmentation
    from perception.figures import write_figures
    from perception.io import scan_from_array
    from perception.pipeline import segment_scan
    scan = synth_cube_clean.scan()
    seg = segment_scan(scan)
    pts = scan.points_m.reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)][::7]
    cloud = scan_from_array(pts)
    files = write_figures(cloud, Segmentation(None, seg.objects), tmp_path)
    names = [f.name for f in files]
    assert names[0] == "cloud.png" and any(n.startswith("face_o") for n in names)
    w, h, img = _png_size(files[0])
    assert (w, h) == (800, 600) and img[..., :3].std() > 0.01


def test_out_that_is_a_file_is_a_usage_error(synth_box_png, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["figures", str(synth_box_png / "box.png"), "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "not a directory" in err and "Traceback" not in err
    from perception.figures import write_figures
    with pytest.raises(ParameterError):
        write_figures(None, None, f)


def test_missing_scan_is_a_usage_error(tmp_path, capsys):
    assert main(["figures", str(tmp_path / "nope.png"), "--out", str(tmp_path / "o")]) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_figures_of_the_real_box_scan(real_dir, tmp_path):
    """The PCL grabber frame (a box on carpet): pictures written, the box faces outlined."""
    from perception.figures import write_figures
    from perception.io import load_scan
    from perception.pipeline import segment_scan
    path = real_dir / "pcl" / "grabber_sequences" / "derived_png" / \
        "frame_20121214T142255.814212_depth.png"
    if not path.exists():
        pytest.skip(f"{path} not found")
    scan = load_scan(path)
    seg = segment_scan(scan)
    files = write_figures(scan, seg, tmp_path)
    names = {f.name for f in files}
    assert IMAGE_FIGURES <= names
    assert _png_size(tmp_path / "translations.png")[:2] == scan.points_m.shape[1::-1]
    # the big box's faces are quadrilaterals with near-right angles and straight sides
    quads = [f.outline for o in seg.objects for f in o.faces
             if f.outline is not None and len(f.outline.corners_2d) == 4 and len(f.points_m) > 5000]
    assert quads
    assert any(np.max(np.abs(q.angles_deg - 90)) < 6 for q in quads)
