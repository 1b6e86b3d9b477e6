"""wreath compile: the warm-up reaches every kernel (so a fresh install compiles them all)."""
from perception.warmup import OFF_PIPELINE, kernels, warm_up


def test_the_warm_up_reaches_every_kernel():
    w = warm_up()
    assert OFF_PIPELINE <= set(kernels())
    assert set(w.compiled) | set(w.missed) | OFF_PIPELINE == set(kernels())
    assert not w.missed, f"kernels the warm-up scenes do not reach: {w.missed}"
    assert w.seconds > 0


def test_kernels_are_the_dispatchers_of_the_kernel_modules():
    ks = kernels()
    assert all(name.split(".")[0].endswith("_kernels") for name in ks)
    assert all(callable(d) and hasattr(d, "signatures") for d in ks.values())


def test_wreath_compile_reports_the_kernels_and_the_missed_ones(capsys, monkeypatch):
    import perception.warmup as warmup_mod
    from bayes.cli import main
    fake = warmup_mod.WarmUp(12.34, ("fep_kernels.a", "fio_kernels.b"), ("side_kernels.c",))
    monkeypatch.setattr(warmup_mod, "warm_up", lambda: fake)
    assert main(["compile"]) == 0
    out = capsys.readouterr().out
    assert "2 kernels compiled or loaded from the cache in 12.3 s" in out
    assert "side_kernels.c" in out.splitlines()[1]


def test_caches_older_than_the_shared_kernel_code_are_cleared(tmp_path, monkeypatch):
    """A cached kernel compiled before a change to jit.py / numeric_kernels.py is deleted
    (numba would reload it as valid), a newer one is kept."""
    import os
    import shutil
    import perception
    import perception.warmup as warmup_mod
    pkg = tmp_path / "perception"
    (pkg / "__pycache__").mkdir(parents=True)
    for name in warmup_mod.SHARED_SOURCES:
        shutil.copy(os.path.join(os.path.dirname(perception.__file__), name), pkg / name)
        os.utime(pkg / name, (2000.0, 2000.0))
    old = pkg / "__pycache__" / "fep_kernels.axes_scan-1.py311.nbi"
    new = pkg / "__pycache__" / "fio_kernels.face_walks-2.py311.1.nbc"
    for f, t in ((old, 1000.0), (new, 3000.0)):
        f.write_bytes(b"x")
        os.utime(f, (t, t))
    (pkg / "__init__.py").write_text("")
    monkeypatch.setattr(warmup_mod, "__package__", "perception_tmpcopy")
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib
    import sys
    pkg.rename(tmp_path / "perception_tmpcopy")
    sys.modules.pop("perception_tmpcopy", None)
    importlib.invalidate_caches()
    assert warmup_mod.clear_stale_caches() == [old.name]
    left = sorted(f.name for f in (tmp_path / "perception_tmpcopy" / "__pycache__").iterdir())
    assert left == [new.name]
