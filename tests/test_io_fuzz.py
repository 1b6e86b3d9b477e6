"""Random and mutated files thrown at the readers: a Scan or a WreathError, nothing else."""
from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from perception import lzf
from perception.errors import WreathError
from perception.io import Scan, load_scan, save_depth_png, save_pcd, save_ply
from perception.camera import KINECT_V1

# WREATH_FUZZ_EXAMPLES=2000 for a longer hunt (random seeds then); the default stays fast
_N = int(os.environ.get("WREATH_FUZZ_EXAMPLES", "120"))
FUZZ = settings(max_examples=_N, deadline=None, derandomize=_N <= 120, database=None,
                suppress_health_check=[HealthCheck.too_slow])

_DIR = Path(tempfile.mkdtemp(prefix="wreath-fuzz-"))


def _samples() -> dict[str, bytes]:
    """Small valid files of every format and encoding, made once."""
    rng = np.random.default_rng(0)
    out = {}
    pts = rng.uniform(-0.3, 0.3, (12, 3))
    pts[:, 2] += 1.0
    col = rng.integers(0, 256, (12, 3), dtype=np.uint8)
    for enc in ("ascii", "binary_little_endian", "binary_big_endian"):
        p = _DIR / f"s_{enc}.ply"
        save_ply(p, pts, normals=np.tile([0, 0, -1.0], (12, 1)), colors=col, encoding=enc)
        out[p.name] = p.read_bytes()
    grid = pts.reshape(3, 4, 3).astype(np.float32)
    grid[0, 0] = np.nan
    for enc in ("ascii", "binary", "binary_compressed"):
        p = _DIR / f"s_{enc}.pcd"
        save_pcd(p, grid, colors=col.reshape(3, 4, 3), encoding=enc)
        out[p.name] = p.read_bytes()
    p = _DIR / "s.png"
    save_depth_png(p, np.full((480, 640), 1.0), KINECT_V1)
    (_DIR / "s.json").unlink()
    out["s.png"] = p.read_bytes()
    buf = io.BytesIO()
    np.save(buf, pts)
    out["s.npy"] = buf.getvalue()
    out["s.xyz"] = b"".join(b"%r %r %r\n" % tuple(r) for r in pts.tolist())
    return out


SAMPLES = _samples()


def _try(name: str, data: bytes):
    path = _DIR / name
    path.write_bytes(data)
    try:
        scan = load_scan(path)
    except WreathError as err:
        msg = str(err)
        assert msg and "\n" not in msg and name in msg
        return None
    assert isinstance(scan, Scan)
    assert np.isfinite(scan.points_m).all(axis=-1).any()
    return scan


def test_samples_are_valid():
    for name, data in SAMPLES.items():
        assert _try(name, data) is not None, name


@FUZZ
@given(st.binary(max_size=2000), st.sampled_from([".ply", ".pcd", ".png", ".tiff", ".npy",
                                                   ".xyz"]))
def test_random_bytes(data, ext):
    _try("random" + ext, data)


@FUZZ
@given(st.sampled_from(sorted(n for n in SAMPLES if n.endswith((".ply", ".pcd")))),
       st.integers(0, 10 ** 9))
def test_truncated(name, cut):
    data = SAMPLES[name]
    _try("cut_" + name, data[:cut % len(data)])


@FUZZ
@given(st.sampled_from(sorted(SAMPLES)), st.lists(st.tuples(st.integers(0, 10 ** 9),
                                                            st.integers(0, 255)),
                                                  min_size=1, max_size=6))
def test_flipped_bytes(name, edits):
    data = bytearray(SAMPLES[name])
    for pos, val in edits:
        data[pos % len(data)] = val
    _try("flip_" + name, bytes(data))


_TOKENS = st.sampled_from(["0", "1", "-1", "3", "12", "999999999999", "nan", "4", "8", "F",
                           "U", "I", "x", "y", "z", "rgb", "rgba", "float", "double", "uchar",
                           "list", "int", "ascii", "binary", "binary_compressed", "vertex",
                           "face", "property", "element", "", "1.5", "e", "\x00", "é"])


@FUZZ
@given(st.sampled_from(sorted(n for n in SAMPLES if n.endswith((".ply", ".pcd")))),
       st.integers(0, 40), st.integers(0, 6), st.lists(_TOKENS, max_size=5),
       st.sampled_from(["replace_token", "replace_line", "insert_line", "delete_line"]))
def test_mutated_headers(name, line_no, tok_no, tokens, how):
    data = SAMPLES[name]
    marker = b"end_header\n" if name.endswith(".ply") else b"\nDATA"
    cut = data.index(marker)
    head, body = data[:cut].decode("latin-1").split("\n"), data[cut:]
    i = line_no % len(head)
    words = head[i].split(" ")
    if how == "replace_token":
        words[tok_no % len(words)] = " ".join(tokens)
        head[i] = " ".join(words)
    elif how == "replace_line":
        head[i] = " ".join(tokens)
    elif how == "insert_line":
        head.insert(i, " ".join(tokens))
    else:
        del head[i]
    _try("mut_" + name, "\n".join(head).encode("latin-1", "replace") + body)


@FUZZ
@given(st.binary(min_size=1, max_size=400), st.integers(0, 5000))
def test_lzf_garbage_raises_lzf_error_only(data, size):
    try:
        out = lzf.decompress(data, size)
    except lzf.LZFError:
        return
    assert len(out) == size


@FUZZ
@given(st.binary(max_size=600))
def test_pcd_compressed_block_garbage(block):
    head = SAMPLES["s_binary_compressed.pcd"]
    cut = head.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    _try("blk.pcd", head[:cut] + block)
