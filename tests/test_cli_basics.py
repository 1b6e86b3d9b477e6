"""The `wreath` entry point: help, version, usage errors, start-up time."""
import subprocess
import sys
import time

import pytest

from bayes.cli import main


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.startswith("wreath ")


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for cmd in ["synth", "demo", "segment", "figures", "concept", "classify",
                "update-priors", "inspect", "calibrate", "compile"]:
        assert cmd in out


def test_usage_error_is_one_line_and_status_2(capsys):
    assert main(["classify"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert main(["no-such-command"]) == 2


def test_help_is_fast_and_imports_no_heavy_package():
    code = ("import sys, time; t=time.perf_counter(); from bayes.cli import build_parser; "
            "build_parser().format_help(); "
            "heavy=[m for m in ('pymc','arviz','matplotlib','pgmpy','pytensor') if m in sys.modules]; "
            "print(heavy, time.perf_counter()-t)")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    wall = time.perf_counter() - t0
    heavy, _ = out.rsplit(" ", 1)
    assert heavy.strip() == "[]"
    assert wall < 3.0  # the whole interpreter start, generous for a loaded CI machine
