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
    s.add_argument("--angle", type=float, metavar="DEG", help="prism base angle alpha (deg)")
    s.add_argument("--distance", type=float, default=1.0, help="camera distance to the object, m")
    s.add_argument("--elevation", type=float, default=35.0, help="camera elevation, deg")
    s.add_argument("--azimuth", type=float, default=30.0, help="camera azimuth, deg")
    s.add_argument("--yaw", type=float, default=0.0, help="object rotation about the table normal, deg")
    s.add_argument("--objects", type=int, default=3, help="number of objects for 'scene'")
    s.add_argument("--noise", choices=["kinect", "none"], default="kinect")
    s.add_argument("--seed", type=int, default=0)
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
    return p


# ----------------------------------------------------------------------------- helpers
def _scan_kwargs(args) -> dict:
    return {"intrinsics": getattr(args, "intrinsics", None),
            "depth_scale": getattr(args, "depth_scale", None)}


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
    from perception import synth, io
    raise NotImplementedError("synth")


def _cmd_demo(args) -> int:
    raise NotImplementedError("demo")


def _cmd_segment(args) -> int:
    raise NotImplementedError("segment")


def _cmd_figures(args) -> int:
    raise NotImplementedError("figures")


def _cmd_concept(args) -> int:
    raise NotImplementedError("concept")


def _cmd_classify(args) -> int:
    raise NotImplementedError("classify")


def _cmd_update_priors(args) -> int:
    raise NotImplementedError("update-priors")


def _cmd_inspect(args) -> int:
    raise NotImplementedError("inspect")


def _cmd_calibrate(args) -> int:
    raise NotImplementedError("calibrate")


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
