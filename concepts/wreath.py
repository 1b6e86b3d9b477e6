"""Wreath-product trees (Leyton): group objects controlling copies of fibers.

A :class:`WreathProduct` node ``F ≀ C`` has a *control* group ``C`` (a
:class:`~concepts.groups.Group`) and one or more *fibers* ``F`` (groups — in
practice the ``{e}`` leaf :class:`~concepts.groups.Identity` — or wreath
products themselves).  The control group is the parent of its fibers: it
acts on the point set that the fibers draw.  Every node carries the measured
fit errors of its level as :class:`Measurement` records.

Notation (the convention of :meth:`WreathProduct.notation`)
---------------------------------------------------------
* ``F ≀ C`` for one fiber; ``≀`` is associative so chains need no brackets:
  ``{e} ≀ ℝ ≀ Z4`` is a square's boundary (a point translated along ℝ draws a
  side, Z4 rotates it into the four sides).
* Several fibers of one control are written ``(F1 ⊕ F2) ≀ C``; ``≀`` binds
  tighter than ``⊕``.  Fibers with the same notation are written once: they are
  copies of one fiber (a box's three visible rectangles are copies of one
  rectangle under the box group).  A rectangle (the paper's Fig. 11) is two
  translations of different lengths under the two reflections,
  ``({e} ≀ ℝ_a ⊕ {e} ≀ ℝ_b) ≀ (Z2 × Z2)``; subscripts name distinct ℝ's.
* A control symbol with spaces is bracketed: ``(Z2 × Z2)``.

Generative semantics: :meth:`WreathProduct.generate` runs the actuation
sequence from the ``{e}`` leaves upwards (translate a point along ℝ to draw a
side, apply every element of a finite control, sample a continuous one) and
returns the ideal point set; :meth:`WreathProduct.residuals` compares an
observation with the tree level by level.

Examples
--------
>>> from concepts.groups import Identity, Translation, Cyclic
>>> from concepts.element import Element
>>> side = WreathProduct(Identity(Element(position=(-0.5, -0.5, 0.0))),
...                      Translation((1.0, 0.0, 0.0), length_m=1.0), label="side")
>>> square = WreathProduct(side, Cyclic(4), label="square")
>>> square.notation()
'{e} ≀ ℝ ≀ Z4'
>>> square.generate(n=3).shape
(8, 3)
"""
from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from typing import Iterator, Sequence, Union

import numpy as np

from perception.errors import ParameterError
from concepts.groups import Group, Identity, Translation, group_from_dict, apply_matrix

__all__ = ["Measurement", "WreathProduct", "LevelResidual", "tree_from_dict"]


# ----------------------------------------------------------------------------- Measurement
def _enc_float(x: float):
    """JSON-safe float: finite floats as themselves (exact via repr), others as strings."""
    x = float(x)
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _dec_float(x) -> float:
    if isinstance(x, str):
        if x not in ("nan", "inf", "-inf"):
            raise ParameterError(f"measurement: bad float string {x!r}")
        return float(x)
    return float(x)


@dataclass(frozen=True)
class Measurement:
    """A measured fit error of one property at one tree level.

    Attributes
    ----------
    value : float
        The fit error, >= 0 (0 = the property holds exactly).
    sigma : float
        Its standard uncertainty under the hypothesis that the property holds
        (same unit as ``value``), from the sensor noise and the point counts.
    n : int
        Number of observations behind the value (points, sides, faces ...).
    unit : str
        ``"m"``, ``"deg"`` or ``"1"`` (dimensionless).
    """

    value: float
    sigma: float
    n: int
    unit: str

    def __post_init__(self):
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "sigma", float(self.sigma))
        object.__setattr__(self, "n", int(self.n))
        object.__setattr__(self, "unit", str(self.unit))

    @property
    def z(self) -> float:
        """``value / sigma`` (inf when sigma is 0 and value is not)."""
        if self.sigma > 0:
            return self.value / self.sigma
        return 0.0 if self.value == 0 else math.inf

    def to_dict(self) -> dict:
        return {"value": _enc_float(self.value), "sigma": _enc_float(self.sigma),
                "n": self.n, "unit": self.unit}

    @classmethod
    def from_dict(cls, d: dict) -> "Measurement":
        try:
            return cls(_dec_float(d["value"]), _dec_float(d["sigma"]), int(d["n"]), str(d["unit"]))
        except (KeyError, TypeError, ValueError) as err:
            raise ParameterError(f"measurement: malformed record {str(d)[:80]!r} ({err})") from None

    def __str__(self) -> str:
        return f"{self.value:.4g} ± {self.sigma:.3g} {self.unit} (n={self.n})"


# ----------------------------------------------------------------------------- primitives
# A primitive is the drawn set of a subtree in closed form: ("point", p), ("segment", p0, p1)
# or ("cloud", P (K, 3), shape) where ``shape`` (or None) describes the surface the samples
# lie on exactly, for exact distances: ("circle", c, a, r), ("tube", c0, a, r, length) (the
# circle at c0 swept along a over [0, length]) or ("sphere", c, r).  Rigid maps keep
# points points, segments segments and shapes shapes.
def _transform_shape(shape, m: np.ndarray):
    if shape is None:
        return None
    lin = m[:3, :3]
    c = apply_matrix(shape[1], m)[0]
    if shape[0] == "sphere":
        return ("sphere", c, shape[2])
    a = lin @ shape[2]
    a = a / np.linalg.norm(a)
    return (shape[0], c, a) + tuple(shape[3:])


def _transform(prim: tuple, m: np.ndarray) -> tuple:
    if prim[0] == "point":
        return ("point", apply_matrix(prim[1], m)[0])
    if prim[0] == "segment":
        p = apply_matrix(np.stack([prim[1], prim[2]]), m)
        return ("segment", p[0], p[1])
    return ("cloud", apply_matrix(prim[1], m), _transform_shape(prim[2], m))


def _shape_distance(points: np.ndarray, shape) -> np.ndarray:
    """Exact distance of points (N, 3) from a circle, tube or sphere."""
    if shape[0] == "sphere":
        return np.abs(np.linalg.norm(points - shape[1], axis=1) - shape[2])
    v = points - shape[1]
    a = shape[2]
    h = v @ a
    rho = np.linalg.norm(v - np.outer(h, a), axis=1)
    if shape[0] == "circle":
        return np.hypot(h, rho - shape[3])
    return np.hypot(h - np.clip(h, 0.0, shape[4]), rho - shape[3])


def _circle_of(p: np.ndarray, axis: np.ndarray, center: np.ndarray):
    """The circle that rotating point p about the line (center, axis) draws."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    c = center + ((p - center) @ a) * a
    r = float(np.linalg.norm(p - c))
    return ("circle", c, a, r)


def _sample_prim(prim: tuple, n: int) -> np.ndarray:
    if prim[0] == "point":
        return prim[1][None, :]
    if prim[0] == "segment":
        t = np.linspace(0.0, 1.0, max(int(n), 2))[:, None]
        return prim[1][None, :] * (1.0 - t) + prim[2][None, :] * t
    return prim[1]


def _prim_key(prim: tuple, decimals: int = 9) -> tuple:
    """Hashable signature of a primitive for de-duplication of coinciding copies."""
    if prim[0] == "point":
        return ("point", tuple(np.round(prim[1], decimals) + 0.0))
    if prim[0] == "segment":
        a, b = tuple(np.round(prim[1], decimals) + 0.0), tuple(np.round(prim[2], decimals) + 0.0)
        return ("segment",) + tuple(sorted([a, b]))
    pts = np.round(prim[1], decimals) + 0.0
    return ("cloud", tuple(map(tuple, np.unique(pts, axis=0))))


def _dedup(prims: list) -> list:
    out, seen = [], set()
    for p in prims:
        k = _prim_key(p)
        if k not in seen:
            seen.add(k)
            out.append(p)
    return out


def _unique_points(p: np.ndarray, decimals: int = 9) -> np.ndarray:
    if len(p) == 0:
        return p.reshape(0, 3)
    _, idx = np.unique(np.round(p, decimals) + 0.0, axis=0, return_index=True)
    return p[np.sort(idx)]


# ----------------------------------------------------------------------------- residuals
@dataclass(frozen=True)
class LevelResidual:
    """How an observation deviates from one level of a tree.

    The level's drawn set (e.g. one side) is copied by the controls of all its
    ancestors (e.g. the four sides); every observed point is assigned to the
    nearest copy.

    Attributes
    ----------
    path : str
        Node path in the tree (``"0"`` the root, ``"0.1"`` its second fiber ...).
    notation, label : str
    n_copies : int
        Number of distinct copies of the level's drawn set.
    rms_m, max_m : float
        RMS and maximum distance of the observed points from their nearest copy, metres.
    copy_rms_m : tuple of float
        Per copy RMS distance (NaN for copies no point is assigned to).
    copy_counts : tuple of int
        Points assigned to each copy.
    straightness_rms_m, direction_deviation_deg, length_deviation_m : tuple of float
        For a segment level ({e} ≀ ℝ): per copy, the RMS distance of its points from
        their own best line, the angle between that line and the copy's direction,
        and the extent of the points along the copy minus the copy's length
        (NaN where fewer than 2 points).  Empty for other levels.
    """

    path: str
    notation: str
    label: str
    n_copies: int
    rms_m: float
    max_m: float
    copy_rms_m: tuple
    copy_counts: tuple
    straightness_rms_m: tuple = ()
    direction_deviation_deg: tuple = ()
    length_deviation_m: tuple = ()


def _distances_to_copies(points: np.ndarray, copies: list) -> tuple:
    """Distance of each point to its nearest copy and that copy's index.

    ``copies`` is a list of primitive lists.  Segments, circles, tubes and spheres
    are measured exactly, points and other clouds via a KD-tree of their samples.
    """
    from scipy.spatial import cKDTree
    n = len(points)
    best = np.full(n, np.inf)
    idx = np.full(n, -1, dtype=np.int64)
    s0, s1, sid, cp, cid = [], [], [], [], []
    for ci, prims in enumerate(copies):
        for pr in prims:
            if pr[0] == "segment":
                s0.append(pr[1]); s1.append(pr[2]); sid.append(ci)
            elif pr[0] == "cloud" and pr[2] is not None:
                d = _shape_distance(points, pr[2])
                better = d < best
                best = np.where(better, d, best)
                idx = np.where(better, ci, idx)
            else:
                pts = _sample_prim(pr, 2)
                cp.append(pts); cid.append(np.full(len(pts), ci))
    if s0:
        a, b, sid_a = np.asarray(s0), np.asarray(s1), np.asarray(sid)
        u = b - a
        uu = np.maximum(np.einsum("ij,ij->i", u, u), 1e-300)
        for start in range(0, n, 4096):
            p = points[start:start + 4096]
            d = p[:, None, :] - a[None, :, :]
            t = np.clip(np.einsum("nmj,mj->nm", d, u) / uu, 0.0, 1.0)
            dist = np.linalg.norm(d - t[..., None] * u[None, :, :], axis=2)
            j = np.argmin(dist, axis=1)
            dj = dist[np.arange(len(p)), j]
            sl = slice(start, start + len(p))
            better = dj < best[sl]
            best[sl] = np.where(better, dj, best[sl])
            idx[sl] = np.where(better, sid_a[j], idx[sl])
    if cp:
        allp, allc = np.concatenate(cp), np.concatenate(cid)
        d, j = cKDTree(allp).query(points)
        better = d < best
        best = np.where(better, d, best)
        idx = np.where(better, allc[j], idx)
    return best, idx


# ----------------------------------------------------------------------------- the tree
Fiber = Union[Group, "WreathProduct"]


class WreathProduct:
    """A wreath-product node ``fiber(s) ≀ control``.

    Parameters
    ----------
    fiber : Group or WreathProduct, or a sequence of them
        The fiber(s) the control acts on; leaves are :class:`~concepts.groups.Identity`.
    control : Group
        The control group (parent of its fibers).
    label : str
        A name for the node (``"side"``, ``"square"``, ``"face 3"`` ...).
    measurements : dict[str, Measurement]
        Measured fit errors of this level, keyed by property name
        (:data:`concepts.library.PROPERTIES`).
    attrs : dict
        Further JSON-safe facts (e.g. ``{"level": "face", "face_id": 3}``).
    """

    def __init__(self, fiber: Fiber | Sequence[Fiber], control: Group, label: str = "",
                 measurements: dict | None = None, attrs: dict | None = None):
        fibers = tuple(fiber) if isinstance(fiber, (list, tuple)) else (fiber,)
        if not fibers:
            raise ParameterError("WreathProduct: needs at least one fiber")
        for f in fibers:
            if not isinstance(f, (Group, WreathProduct)):
                raise ParameterError(f"WreathProduct: a fiber must be a Group or WreathProduct, "
                                     f"got {type(f).__name__}")
        if not isinstance(control, Group):
            raise ParameterError(f"WreathProduct: control must be a Group, got {type(control).__name__}")
        meas = dict(measurements or {})
        for k, v in meas.items():
            if not isinstance(v, Measurement):
                raise ParameterError(f"WreathProduct: measurement {k!r} is not a Measurement")
        self.fibers = fibers
        self.control = control
        self.label = str(label)
        self.measurements = meas
        self.attrs = copy.deepcopy(dict(attrs or {}))

    # -- structure
    @property
    def fiber(self) -> Fiber | tuple:
        """The fiber (or the tuple of fibers when there are several)."""
        return self.fibers[0] if len(self.fibers) == 1 else self.fibers

    @property
    def level(self) -> str | None:
        """``attrs["level"]`` (``"face"`` or ``"object"``) when set."""
        return self.attrs.get("level")

    def children(self) -> tuple:
        """The fibers that are wreath products themselves."""
        return tuple(f for f in self.fibers if isinstance(f, WreathProduct))

    def walk(self) -> Iterator["WreathProduct"]:
        """Yield every wreath-product node, depth first, parents before fibers."""
        yield self
        for c in self.children():
            yield from c.walk()

    def walk_paths(self, path: str = "0") -> Iterator[tuple]:
        """Yield ``(path, node)`` pairs; the root is ``"0"``, its k-th fiber ``"0.k"``."""
        yield path, self
        for k, f in enumerate(self.fibers):
            if isinstance(f, WreathProduct):
                yield from f.walk_paths(f"{path}.{k}")

    def faces(self) -> tuple:
        """The nodes marked ``level == "face"`` (the face trees of an object tree)."""
        return tuple(n for n in self.walk() if n.level == "face")

    def all_measurements(self) -> dict:
        """Measurements of this node and its descendants down to (not into) nested
        face trees, merged; a node's own keys win over its descendants'."""
        out: dict = {}
        for c in reversed(self.children()):
            if c.level == "face" and self.level != "face":
                continue
            for k, v in c.all_measurements().items():
                out.setdefault(k, v)
        out.update(self.measurements)
        return out

    def depth(self) -> int:
        return 1 + max((c.depth() for c in self.children()), default=0)

    # -- notation and printing
    def notation(self) -> str:
        """The wreath-product notation, e.g. ``{e} ≀ ℝ ≀ Z4`` (see the module docstring)."""
        parts: list[str] = []
        for f in self.fibers:
            s = f.notation() if isinstance(f, WreathProduct) else f.symbol
            if s not in parts:
                parts.append(s)
        fib = parts[0] if len(parts) == 1 else "(" + " ⊕ ".join(parts) + ")"
        c = self.control.symbol
        if " " in c:
            c = f"({c})"
        return f"{fib} ≀ {c}"

    def pretty(self) -> str:
        """A multi-line tree: each node's control group with its parameters, label and
        measurements; ``{e}`` leaves with their position."""
        lines = [self.notation()]

        def rec(node, prefix: str, last: bool):
            branch = "└─ " if last else "├─ "
            if isinstance(node, WreathProduct):
                head = node.control.describe()
                if node.label:
                    head += f"  «{node.label}»"
                lines.append(prefix + branch + head)
                sub = prefix + ("   " if last else "│  ")
                for k, v in node.measurements.items():
                    lines.append(sub + f"· {k} = {v}")
                for i, f in enumerate(node.fibers):
                    rec(f, sub, i == len(node.fibers) - 1)
            elif isinstance(node, Identity):
                pos = ", ".join(f"{x:.4g}" for x in node.element.position)
                extra = f", path of {len(node.path)} {{e}}" if node.path else ""
                lines.append(prefix + branch + f"{{e}} at ({pos}){extra}")
            else:
                lines.append(prefix + branch + node.describe())

        rec(self, "", True)
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"WreathProduct({self.notation()!r}, label={self.label!r})"

    # -- serialisation
    def to_dict(self) -> dict:
        """JSON-safe nested dict (exact: floats stay Python floats, non-finite as strings)."""
        return {"label": self.label,
                "control": self.control.to_dict(),
                "fibers": [f.to_dict() for f in self.fibers],
                "measurements": {k: v.to_dict() for k, v in self.measurements.items()},
                "attrs": copy.deepcopy(self.attrs),
                "notation": self.notation()}

    @classmethod
    def from_dict(cls, d: dict) -> "WreathProduct":
        """Rebuild a tree from :meth:`to_dict`.

        Raises
        ------
        ParameterError
            When the document is not a wreath-product tree.
        """
        if not isinstance(d, dict) or "control" not in d or "fibers" not in d:
            raise ParameterError(f"wreath tree: expected a dict with 'control' and 'fibers', "
                                 f"got {str(d)[:80]!r}")
        try:
            if not isinstance(d["fibers"], list) or not isinstance(d.get("measurements", {}), dict) \
                    or not isinstance(d.get("attrs", {}), dict):
                raise TypeError("'fibers' must be a list, 'measurements' and 'attrs' dicts")
            fibers = [cls.from_dict(f) if isinstance(f, dict) and "control" in f
                      else group_from_dict(f) for f in d["fibers"]]
            meas = {str(k): Measurement.from_dict(v) for k, v in d.get("measurements", {}).items()}
            return cls(fibers, group_from_dict(d["control"]), label=str(d.get("label", "")),
                       measurements=meas, attrs=d.get("attrs", {}))
        except ParameterError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
            raise ParameterError(f"wreath tree: malformed document ({type(err).__name__}: {err})") \
                from None

    def to_json(self, indent: int | None = None) -> str:
        """The tree as JSON text; ``from_json(to_json())`` is exact."""
        return json.dumps(self.to_dict(), indent=indent, ensure_ascii=False, allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> "WreathProduct":
        try:
            d = json.loads(text)
        except (TypeError, ValueError) as err:
            raise ParameterError(f"wreath tree: invalid JSON ({err})") from None
        return cls.from_dict(d)

    def __eq__(self, other) -> bool:
        return isinstance(other, WreathProduct) and self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def to_networkx(self):
        """A :class:`networkx.DiGraph`: one node per tree node (path ids ``"0"``, ``"0.1"`` ...),
        edges from each control to its fibers.

        Node attributes: ``kind`` ("wreath" or "element"), ``group`` (the control's
        symbol, ``{e}`` for leaves), ``label``, ``measurements`` (dict of
        :class:`Measurement`), ``notation``, ``params`` (the group's parameters).
        """
        import networkx as nx
        g = nx.DiGraph(notation=self.notation())

        def rec(node, path):
            if isinstance(node, WreathProduct):
                g.add_node(path, kind="wreath", group=node.control.symbol, label=node.label,
                           measurements=dict(node.measurements), notation=node.notation(),
                           params=node.control.params(), attrs=dict(node.attrs))
                for k, f in enumerate(node.fibers):
                    child = f"{path}.{k}"
                    rec(f, child)
                    g.add_edge(path, child, relation="controls")
            else:
                g.add_node(path, kind="element" if isinstance(node, Identity) else "group",
                           group=node.symbol, label="", measurements={}, notation=node.symbol,
                           params=node.params(), attrs={})

        rec(self, "0")
        return g

    # -- generative semantics
    def primitives(self, n: int = 32) -> list:
        """The drawn set in closed form: a list of ``("point", p)``, ``("segment", p0, p1)``
        and ``("cloud", P, shape)`` primitives (continuous controls sampled with ``n``
        elements; ``shape`` the exact circle / tube / sphere the samples lie on, or None)."""
        fib: list = []
        for f in self.fibers:
            if isinstance(f, WreathProduct):
                fib.extend(f.primitives(n))
            elif isinstance(f, Identity):
                fib.append(("point", f.position_m.copy()))
            else:
                fib.append(("cloud", f.act(np.zeros((1, 3))), None))
        c = self.control
        out: list = []
        if isinstance(c, Translation):
            for pr in fib:
                if pr[0] == "point":
                    out.append(("segment", pr[1], pr[1] + c.length_m * c.direction))
                    continue
                base = _sample_prim(pr, n)
                shape = None
                if pr[0] == "cloud" and pr[2] is not None and pr[2][0] == "circle":
                    cs = pr[2]
                    dot = float(cs[2] @ c.direction)
                    if abs(abs(dot) - 1.0) < 1e-9:       # swept along its axis: a tube
                        shape = ("tube", cs[1], cs[2] * np.sign(dot), cs[3], c.length_m)
                out.append(("cloud", np.concatenate(
                    [base + t * c.direction for t in c.parameters(n)]), shape))
        elif c.finite:
            for m in c.elements():
                out.extend(_transform(pr, m) for pr in fib)
        else:
            mats = c.sample(n)
            for pr in fib:
                base = _sample_prim(pr, n)
                shape = None
                if pr[0] == "point" and c.kind == "so2":
                    shape = _circle_of(pr[1], c.axis, c.center_m)
                elif pr[0] == "point" and c.kind == "so3":
                    shape = ("sphere", c.center_m.copy(), float(np.linalg.norm(pr[1] - c.center_m)))
                out.append(("cloud", np.concatenate([apply_matrix(base, m) for m in mats]), shape))
        return _dedup(out)

    def generate(self, n: int = 32) -> np.ndarray:
        """The ideal point set (M, 3) of the concept, by running the actuation sequence.

        Parameters
        ----------
        n : int
            Points per generated segment and samples per continuous group (>= 2).
        """
        if int(n) < 2:
            raise ParameterError(f"generate: n must be >= 2, got {n}")
        prims = self.primitives(int(n))
        pts = np.concatenate([_sample_prim(p, int(n)) for p in prims]) if prims else np.zeros((0, 3))
        return _unique_points(pts)

    def _control_copies(self, n: int) -> list:
        c = self.control
        if isinstance(c, Translation):
            return [c.element(t) for t in c.parameters(n)]
        return list(c.elements()) if c.finite else list(c.sample(n))

    def residuals(self, points_m, n: int = 32) -> dict:
        """Compare observed points (N, 3) with the tree level by level.

        The root's level takes all points.  Each node hands its points down to
        its fibers: a point goes to the fiber with the nearest copy (copies are the
        fiber's drawn set moved by the node's and all ancestors' controls), so the
        sides of a rectangle each get their own points.  Every level reports the
        distances of its points from its nearest copy; a segment level ({e} ≀ ℝ)
        adds per copy straightness, direction and length deviations.

        Returns
        -------
        dict[str, LevelResidual]
            Keyed by node path, root (``"0"``) first.  For the tree's own
            :meth:`generate` points (same ``n``) every distance is zero.
        """
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise ParameterError("residuals: points must be a non-empty finite (N, 3) array")
        n = int(n)
        out: dict = {}

        def copies_of(node: "WreathProduct", mats: list) -> list:
            base = node.primitives(n)
            copies, seen = [], set()
            for m in mats:
                cp = [_transform(p, m) for p in base]
                key = tuple(sorted(_prim_key(p) for p in cp))
                if key not in seen:
                    seen.add(key)
                    copies.append(cp)
            return copies

        def level(node, path, q, copies):
            nan = float("nan")
            if len(q) == 0:
                out[path] = LevelResidual(path, node.notation(), node.label, len(copies), nan, nan,
                                          tuple(nan for _ in copies), tuple(0 for _ in copies))
                return
            dist, idx = _distances_to_copies(q, copies)
            counts = np.bincount(idx, minlength=len(copies))
            crms = tuple(float(np.sqrt(np.mean(dist[idx == k] ** 2))) if counts[k] else nan
                         for k in range(len(copies)))
            straight, dirdev, lendev = (), (), ()
            if (isinstance(node.control, Translation) and len(node.fibers) == 1
                    and isinstance(node.fibers[0], Identity)):
                s_l, d_l, l_l = [], [], []
                tie = 1e-12 * (1.0 + float(np.max(np.abs(q))))
                for k, cp in enumerate(copies):
                    seg = cp[0]
                    # the copy's points, sharing ties (a corner belongs to both its sides)
                    dk, _ = _distances_to_copies(q, [cp])
                    qk = q[dk <= dist + tie]
                    u = seg[2] - seg[1]
                    length = float(np.linalg.norm(u))
                    if len(qk) < 2 or length == 0.0:
                        s_l.append(nan); d_l.append(nan); l_l.append(nan)
                        continue
                    u = u / length
                    c = qk.mean(axis=0)
                    _, _, vt = np.linalg.svd(qk - c, full_matrices=False)
                    d = vt[0]
                    r = (qk - c) - np.outer((qk - c) @ d, d)
                    s_l.append(float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))))
                    d_l.append(float(np.degrees(np.arctan2(np.linalg.norm(np.cross(d, u)),
                                                           abs(float(d @ u))))))
                    proj = (qk - seg[1]) @ u
                    l_l.append(float(proj.max() - proj.min() - length))
                straight, dirdev, lendev = tuple(s_l), tuple(d_l), tuple(l_l)
            out[path] = LevelResidual(path=path, notation=node.notation(), label=node.label,
                                      n_copies=len(copies),
                                      rms_m=float(np.sqrt(np.mean(dist ** 2))),
                                      max_m=float(np.max(dist)),
                                      copy_rms_m=crms, copy_counts=tuple(int(x) for x in counts),
                                      straightness_rms_m=straight, direction_deviation_deg=dirdev,
                                      length_deviation_m=lendev)

        def rec(node: "WreathProduct", path: str, mats: list, q: np.ndarray, copies: list):
            level(node, path, q, copies)
            # the fibers' copies: moved by this node's control, then by the ancestors'
            child_mats = [a @ b for a in mats for b in node._control_copies(n)]
            kids = [(k, f) for k, f in enumerate(node.fibers) if isinstance(f, WreathProduct)]
            if not kids:
                return
            kid_copies = [copies_of(f, child_mats) for _, f in kids]
            if len(q) and len(kids) > 1:
                dk = np.stack([_distances_to_copies(q, cps)[0] for cps in kid_copies])
                tie = 1e-12 * (1.0 + float(np.max(np.abs(q))))
                member = dk <= dk.min(axis=0) + tie       # ties shared: a corner is on both sides
            else:
                member = np.ones((len(kids), len(q)), dtype=bool)
            for j, (k, f) in enumerate(kids):
                rec(f, f"{path}.{k}", child_mats, q[member[j]], kid_copies[j])

        eye = [np.eye(4)]
        rec(self, "0", eye, pts, copies_of(self, eye))
        return out


def tree_from_dict(d: dict) -> WreathProduct:
    """Alias of :meth:`WreathProduct.from_dict`."""
    return WreathProduct.from_dict(d)
