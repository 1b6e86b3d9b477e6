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
