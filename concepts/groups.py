"""Group objects whose elements act on points as 4x4 homogeneous matrices.

Each class here is semantically a mathematical group: it has an identity, a
composition (the matrix product), inverses, an order (finite groups), its
elements (finite groups) or a parametrisation and samples (continuous groups),
and it acts on points ``(N, 3)`` in metres.  The groups are the building
blocks of Leyton's wreath products (:mod:`concepts.wreath`):

=====================  ========  ===========================================
class                  symbol    what it is
=====================  ========  ===========================================
:class:`Identity`      ``{e}``   the trivial group; carries the {e} element(s)
:class:`Translation`   ``ℝ``     translations along one direction (a side)
:class:`Reflection`    ``Z2``    reflection about a plane (a line in a face)
:class:`HalfTurn`      ``Z2``    rotation by 180° about an axis
:class:`Cyclic`        ``Zn``    rotations by multiples of 360°/n about an axis
:class:`Dihedral`      ``Dn``    Zn plus n reflections
:class:`SO2`           ``SO(2)`` all rotations about an axis
:class:`SO3`           ``SO(3)`` all rotations about a centre
:class:`BoxRotations`  ``D2``    rotations of a box (order 4)
:class:`CubeRotations` ``O``     rotations of a cube (order 24, octahedral)
:class:`DirectProduct` ``G × H`` commuting product, e.g. ``Z2 × Z2``
=====================  ========  ===========================================

Line parameters (documented convention).  A bounded :class:`Translation`
keeps its end points ``start_m`` and ``end_m``.  Its line is stored as
point + unit direction; :meth:`Translation.line_2d` gives the 2-D line
``a x + b y + c = 0`` (unit ``(a, b)``) of its projection onto the ``z = 0``
plane (the plane frame of a face), and :meth:`Translation.plane_params`
gives ``(a, b, c, d)`` of the plane ``a x + b y + c z + d = 0`` that contains
the line and is perpendicular to a given face normal, the paper's way of
writing a face's side as the 2-D line / plane through it.

Examples
--------
>>> import numpy as np
>>> z4 = Cyclic(4)
>>> z4.order, z4.symbol
(4, 'Z4')
>>> np.round(z4.act([[1.0, 0, 0]], z4.elements()[1]), 12)
array([[0., 1., 0.]])
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from perception.errors import ParameterError

__all__ = [
    "Group", "Identity", "Translation", "Reflection", "HalfTurn", "Cyclic", "Dihedral",
    "SO2", "SO3", "BoxRotations", "CubeRotations", "DirectProduct",
    "check_matrix", "translation_matrix", "rotation_matrix", "reflection_matrix",
    "apply_matrix", "group_from_dict", "GROUP_TYPES",
]

_EYE4 = np.eye(4)


# ----------------------------------------------------------------------------- helpers
def check_matrix(m, name: str = "matrix") -> np.ndarray:
    """Validate a 4x4 homogeneous matrix and return it as float64.

    Raises
    ------
    ParameterError
        When ``m`` is not a finite 4x4 array.
    """
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4):
        raise ParameterError(f"{name}: expected a 4x4 homogeneous matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{name}: matrix has non-finite entries")
    return a


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ParameterError(f"{name}: expected a finite 3-vector, got {np.asarray(v).tolist()}")
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise ParameterError(f"{name}: vector has zero length")
    # keep vectors that are already unit (exact JSON round trips)
    return a if abs(n - 1.0) <= 1e-12 else a / n


def _vec3(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ParameterError(f"{name}: expected a finite 3-vector, got {np.asarray(v).tolist()}")
    return a


def translation_matrix(t_m) -> np.ndarray:
    """4x4 matrix translating by ``t_m`` (3,), metres."""
    m = np.eye(4)
    m[:3, 3] = np.asarray(t_m, dtype=np.float64)
    return m


def _rotation3(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues' rotation matrix about a unit axis."""
    x, y, z = axis
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    C = 1.0 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def rotation_matrix(axis, angle_deg: float, center_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 rotation by ``angle_deg`` about the line through ``center_m`` along ``axis``."""
    a = _unit(axis, "axis")
    c = _vec3(center_m, "center_m")
    r = _rotation3(a, math.radians(angle_deg))
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = c - r @ c
    return m


def reflection_matrix(normal, point_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 reflection across the plane through ``point_m`` with normal ``normal``."""
    n = _unit(normal, "normal")
    p = _vec3(point_m, "point_m")
    r = np.eye(3) - 2.0 * np.outer(n, n)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = p - r @ p
    return m


def apply_matrix(points_m, matrix) -> np.ndarray:
    """Apply a 4x4 homogeneous matrix to points (N, 3); returns (N, 3)."""
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    m = np.asarray(matrix, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def _rotation_angle_about(m: np.ndarray, axis: np.ndarray) -> float:
    """Best rotation angle (rad) about ``axis`` of the linear part of ``m`` (least squares)."""
    r = m[:3, :3]
    # r = c (I - aa^T) + s [a]x + aa^T ; project onto the two basis matrices
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    p = np.eye(3) - np.outer(axis, axis)
    c = float(np.sum(r * p)) / 2.0
    s = float(np.sum(r * k)) / 2.0
    return math.atan2(s, c)


def _fl(v) -> list:
    """Floats of an array as a (nested) list of Python floats (exact via repr in JSON)."""
    return np.asarray(v, dtype=np.float64).tolist()


# ----------------------------------------------------------------------------- base
class Group:
    """A group of rigid (or affine) transformations acting on points in 3-D.

    Subclasses set :attr:`symbol` (the notation), :attr:`finite`, and implement
    :meth:`elements` (finite groups) or :meth:`element` / :meth:`sample` and
    :meth:`distance` (continuous groups).  The operator is the matrix product.
    """

    symbol: str = "G"
    finite: bool = True
    kind: str = "group"

    # -- group operations
    def identity(self) -> np.ndarray:
        """The identity element, a 4x4 matrix."""
        return np.eye(4)

    @staticmethod
    def compose(a, b) -> np.ndarray:
        """The group operation ``a ∘ b`` (apply ``b`` first), the matrix product."""
        return np.asarray(a, dtype=np.float64) @ np.asarray(b, dtype=np.float64)

    @staticmethod
    def inverse(a) -> np.ndarray:
        """The inverse element."""
        return np.linalg.inv(np.asarray(a, dtype=np.float64))

    @property
    def order(self) -> float:
        """Number of elements (``math.inf`` for continuous groups)."""
        return len(self.elements()) if self.finite else math.inf

    def elements(self) -> tuple:
        """All elements of a finite group as 4x4 matrices (identity first)."""
        raise TypeError(f"{self.symbol} is a continuous group: use sample()")

    def sample(self, n: int = 16, rng=None) -> tuple:
        """``n`` elements: all elements of a finite group (``n`` ignored), a regular or
        random (when ``rng`` is given) sample of a continuous group."""
        return self.elements()

    def distance(self, m) -> float:
        """Max-abs distance of matrix ``m`` from the nearest element of the group."""
        m = np.asarray(m, dtype=np.float64)
        return float(min(np.max(np.abs(m - e)) for e in self.elements()))

    def contains(self, m, tol: float = 1e-6) -> bool:
        """Whether ``m`` is an element of the group within ``tol`` (max-abs)."""
        return self.distance(m) <= tol

    def act(self, points_m, element=None) -> np.ndarray:
        """Apply one element (default: every element of a finite group, stacked) to points (N, 3)."""
        if element is None:
            return np.concatenate([apply_matrix(points_m, e) for e in self.sample()], axis=0)
        return apply_matrix(points_m, element)

    # -- description
    def params(self) -> dict:
        """Constructor parameters as JSON-safe values (floats as lists)."""
        return {}

    def to_dict(self) -> dict:
        return {"type": type(self).__name__, **self.params()}

    def describe(self) -> str:
        """One-line description with the parameters."""
        p = ", ".join(f"{k}={_short(v)}" for k, v in self.params().items()
                      if k not in ("path", "element"))
        return f"{self.symbol}" + (f" [{type(self).__name__}: {p}]" if p else f" [{type(self).__name__}]")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.params().items())})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash((type(self).__name__, self.symbol))


def _short(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return "{…}"
    return str(v)


# ----------------------------------------------------------------------------- {e}
class Identity(Group):
    """The trivial group ``{e}``; as a wreath-product leaf it carries the {e} element.

    Parameters
    ----------
    element : concepts.element.Element or None
        The {e} element the tree's actuation starts from (its position is the point
        that the parent's control moves), default a point at the origin.
    path : sequence of Element
        Observed {e} elements (e.g. a focal-interest-operator path), kept for the record.
    """

    symbol = "{e}"
    finite = True
    kind = "identity"

    def __init__(self, element=None, path: Sequence = ()):
        from concepts.element import Element
        self.element = element if element is not None else Element(position=(0.0, 0.0, 0.0))
        self.path = tuple(path)

    def elements(self) -> tuple:
        return (np.eye(4),)

    def distance(self, m) -> float:
        return float(np.max(np.abs(np.asarray(m, dtype=np.float64) - _EYE4)))

    @property
    def position_m(self) -> np.ndarray:
        return np.asarray(self.element.position, dtype=np.float64)

    def params(self) -> dict:
        d = {"element": self.element.to_dict()}
        if self.path:
            d["path"] = [e.to_dict() for e in self.path]
        return d

    @classmethod
    def from_params(cls, d: dict) -> "Identity":
        from concepts.element import Element
        return cls(element=Element.from_dict(d["element"]),
                   path=tuple(Element.from_dict(e) for e in d.get("path", ())))


# ----------------------------------------------------------------------------- ℝ
class Translation(Group):
    """The translation group ℝ along a unit direction; optionally a bounded segment.

    Elements are ``T(t) = translate(t * direction)`` for real ``t`` (metres).  A
    segment (``start_m`` and ``end_m``, or ``start_m`` and ``length_m``) bounds the
    parameter to ``[0, length_m]`` for generation and sampling; the group itself
    stays ℝ.

    Parameters
    ----------
    direction : (3,)
        Direction of translation (normalised here).
    start_m, end_m : (3,) or None
        End points of the bounded segment, metres.
    length_m : float or None
        Extent of the segment (default ``|end - start|``, or 1 m).
    name : str
        Optional subscript for the notation, e.g. ``"a"`` gives ``ℝ_a``.
    """

    finite = False
    kind = "translation"

    def __init__(self, direction=(1.0, 0.0, 0.0), start_m=None, end_m=None,
                 length_m: float | None = None, name: str = ""):
        if end_m is not None and start_m is not None:
            s, e = _vec3(start_m, "start_m"), _vec3(end_m, "end_m")
            d = e - s
            if np.linalg.norm(d) < 1e-12:
                raise ParameterError("Translation: start_m and end_m coincide")
            direction = d
            length_m = float(np.linalg.norm(d)) if length_m is None else length_m
        self.direction = _unit(direction, "direction")
        self.start_m = None if start_m is None else _vec3(start_m, "start_m")
        if length_m is None:
            length_m = 1.0
        if not (np.isfinite(length_m) and length_m >= 0):
            raise ParameterError(f"Translation: length_m must be finite and >= 0, got {length_m}")
        self.length_m = float(length_m)
        self.name = str(name)

    @property
    def symbol(self) -> str:  # type: ignore[override]
        return "ℝ" + (f"_{self.name}" if self.name else "")

    @property
    def end_m(self):
        """End point of the segment (None when unanchored)."""
        return None if self.start_m is None else self.start_m + self.length_m * self.direction

    def element(self, t_m: float) -> np.ndarray:
        """The translation by ``t_m`` metres along the direction."""
        return translation_matrix(float(t_m) * self.direction)

    def parameters(self, n: int) -> np.ndarray:
        """``n`` evenly spaced parameters over the segment ``[0, length_m]``."""
        return np.linspace(0.0, self.length_m, max(int(n), 1))

    def sample(self, n: int = 16, rng=None) -> tuple:
        if rng is None:
            ts = self.parameters(n)
        else:
            ts = np.random.default_rng(rng).uniform(-self.length_m, self.length_m, int(n))
        return tuple(self.element(t) for t in ts)

    def distance(self, m) -> float:
        m = np.asarray(m, dtype=np.float64)
        lin = np.max(np.abs(m[:3, :3] - np.eye(3)))
        t = m[:3, 3]
        perp = t - (t @ self.direction) * self.direction
        bottom = np.max(np.abs(m[3] - _EYE4[3]))
        return float(max(lin, np.max(np.abs(perp)), bottom))

    def line_2d(self) -> tuple:
        """``(a, b, c)`` of the line ``a x + b y + c = 0`` of the segment projected onto z = 0.

        ``(a, b)`` is the unit normal of the projected direction; requires an anchored
        segment whose direction is not along z.
        """
        p = self.start_m if self.start_m is not None else np.zeros(3)
        d = self.direction[:2]
        nd = float(np.linalg.norm(d))
        if nd < 1e-12:
            raise ParameterError("Translation.line_2d: direction is perpendicular to the z = 0 plane")
        a, b = -d[1] / nd, d[0] / nd
        return (float(a), float(b), float(-(a * p[0] + b * p[1])))

    def plane_params(self, face_normal=(0.0, 0.0, 1.0)) -> tuple:
        """``(a, b, c, d)`` of the plane through the line, perpendicular to ``face_normal``."""
        fn = _unit(face_normal, "face_normal")
        n = np.cross(self.direction, fn)
        if np.linalg.norm(n) < 1e-12:
            raise ParameterError("Translation.plane_params: face_normal is parallel to the direction")
        n = n / np.linalg.norm(n)
        p = self.start_m if self.start_m is not None else np.zeros(3)
        return (float(n[0]), float(n[1]), float(n[2]), float(-(n @ p)))

    def params(self) -> dict:
        d = {"direction": _fl(self.direction), "length_m": float(self.length_m)}
        if self.start_m is not None:
            d["start_m"] = _fl(self.start_m)
        if self.name:
            d["name"] = self.name
        return d

    @classmethod
    def from_params(cls, d: dict) -> "Translation":
        return cls(direction=d["direction"], start_m=d.get("start_m"), length_m=d["length_m"],
                   name=d.get("name", ""))


# ----------------------------------------------------------------------------- finite
class _Finite(Group):
    """A finite group given by its element list (computed once)."""

    _cache: tuple | None = None

    def _make(self) -> list:
        raise NotImplementedError

    def elements(self) -> tuple:
        if self._cache is None:
            self._cache = tuple(np.asarray(e, dtype=np.float64) for e in self._make())
        return self._cache


class Reflection(_Finite):
    """Z2 = {e, reflection across a plane}.  In a face (plane frame z = 0) the plane
    ``normal = (a, b, 0)`` through ``point_m`` is the reflection about the 2-D line
    perpendicular to ``(a, b)``; see :meth:`about_line_2d`.

    Parameters
    ----------
    normal : (3,)
        Normal of the mirror plane.
    point_m : (3,)
        A point on the mirror plane.
    """

    symbol = "Z2"
    kind = "reflection"

    def __init__(self, normal=(1.0, 0.0, 0.0), point_m=(0.0, 0.0, 0.0)):
        self.normal = _unit(normal, "normal")
        self.point_m = _vec3(point_m, "point_m")

    @classmethod
    def about_line_2d(cls, direction_deg: float, point_m=(0.0, 0.0, 0.0),
                      face_normal=(0.0, 0.0, 1.0)) -> "Reflection":
        """Reflection about the line in a face through ``point_m`` at ``direction_deg``
        (in the plane frame x-y when ``face_normal`` is z)."""
        fn = _unit(face_normal, "face_normal")
        u = np.cross(fn, [1.0, 0.0, 0.0]) if abs(fn[0]) < 0.9 else np.cross(fn, [0.0, 1.0, 0.0])
        u = np.cross(u, fn)
        u /= np.linalg.norm(u)
        v = np.cross(fn, u)
        a = math.radians(direction_deg)
        line_dir = math.cos(a) * u + math.sin(a) * v
        return cls(np.cross(line_dir, fn), point_m)

    def _make(self) -> list:
        return [np.eye(4), reflection_matrix(self.normal, self.point_m)]

    def params(self) -> dict:
        return {"normal": _fl(self.normal), "point_m": _fl(self.point_m)}

    @classmethod
    def from_params(cls, d):
        return cls(d["normal"], d["point_m"])


class Cyclic(_Finite):
    """Zn: rotations by ``k * 360/n`` degrees about an axis through a centre.

    Parameters
    ----------
    n : int >= 1
    axis : (3,)
    center_m : (3,)
    """

    kind = "cyclic"

    def __init__(self, n: int = 4, axis=(0.0, 0.0, 1.0), center_m=(0.0, 0.0, 0.0)):
        if int(n) != n or n < 1:
            raise ParameterError(f"Cyclic: n must be an integer >= 1, got {n}")
        self.n = int(n)
        self.axis = _unit(axis, "axis")
        self.center_m = _vec3(center_m, "center_m")

    @property
    def symbol(self) -> str:  # type: ignore[override]
        return f"Z{self.n}"

    def _make(self) -> list:
        return [np.eye(4)] + [rotation_matrix(self.axis, 360.0 * k / self.n, self.center_m)
                              for k in range(1, self.n)]

    def params(self) -> dict:
        return {"n": self.n, "axis": _fl(self.axis), "center_m": _fl(self.center_m)}

    @classmethod
    def from_params(cls, d):
        return cls(d["n"], d["axis"], d["center_m"])


class HalfTurn(Cyclic):
    """Z2 as the rotation by 180° about an axis (a rhomboid's point symmetry in its plane)."""

    kind = "halfturn"

    def __init__(self, axis=(0.0, 0.0, 1.0), center_m=(0.0, 0.0, 0.0)):
        super().__init__(2, axis, center_m)

    def params(self) -> dict:
        return {"axis": _fl(self.axis), "center_m": _fl(self.center_m)}

    @classmethod
    def from_params(cls, d):
        return cls(d["axis"], d["center_m"])


class Dihedral(_Finite):
    """Dn: the n rotations of Zn about ``axis`` plus n reflections across planes that
    contain the axis, the first one containing ``mirror_direction``.  Order 2n.
    """

    kind = "dihedral"

    def __init__(self, n: int = 4, axis=(0.0, 0.0, 1.0), center_m=(0.0, 0.0, 0.0),
                 mirror_direction=None):
        if int(n) != n or n < 1:
            raise ParameterError(f"Dihedral: n must be an integer >= 1, got {n}")
        self.n = int(n)
        self.axis = _unit(axis, "axis")
        self.center_m = _vec3(center_m, "center_m")
        if mirror_direction is None:
            t = np.array([1.0, 0.0, 0.0]) if abs(self.axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            mirror_direction = t - (t @ self.axis) * self.axis
        md = _unit(mirror_direction, "mirror_direction")
        md = md - (md @ self.axis) * self.axis
        self.mirror_direction = _unit(md, "mirror_direction")

    @property
    def symbol(self) -> str:  # type: ignore[override]
        return f"D{self.n}"

    def _make(self) -> list:
        rots = [np.eye(4)] + [rotation_matrix(self.axis, 360.0 * k / self.n, self.center_m)
                              for k in range(1, self.n)]
        mirror = reflection_matrix(np.cross(self.axis, self.mirror_direction), self.center_m)
        return rots + [r @ mirror for r in rots]

    def params(self) -> dict:
        return {"n": self.n, "axis": _fl(self.axis), "center_m": _fl(self.center_m),
                "mirror_direction": _fl(self.mirror_direction)}

    @classmethod
    def from_params(cls, d):
        return cls(d["n"], d["axis"], d["center_m"], d["mirror_direction"])


def _frame_from(axes) -> np.ndarray:
    """A right-handed orthonormal 3x3 frame (columns) from up to 3 axis vectors."""
    a = np.asarray(axes, dtype=np.float64).reshape(3, 3)
    if np.max(np.abs(a @ a.T - np.eye(3))) <= 1e-12 and np.linalg.det(a) > 0:
        return a.T.copy()     # already a right-handed orthonormal frame: keep it exactly
    q, r = np.linalg.qr(a.T)
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 2] = -q[:, 2]
    return q


class BoxRotations(_Finite):
    """The rotation group of a box with three distinct edge lengths: the identity and
    the three half-turns about its axes (D2 ≅ Z2 × Z2, order 4).

    Parameters
    ----------
    axes : (3, 3)
        The box's edge directions as rows (orthonormalised here, right-handed).
    center_m : (3,)
    """

    symbol = "D2"
    kind = "box"

    def __init__(self, axes=np.eye(3), center_m=(0.0, 0.0, 0.0)):
        self.frame = _frame_from(axes)
        self.center_m = _vec3(center_m, "center_m")

    def _make(self) -> list:
        return [np.eye(4)] + [rotation_matrix(self.frame[:, i], 180.0, self.center_m) for i in range(3)]

    def params(self) -> dict:
        return {"axes": _fl(self.frame.T), "center_m": _fl(self.center_m)}

    @classmethod
    def from_params(cls, d):
        return cls(d["axes"], d["center_m"])


class CubeRotations(_Finite):
    """The rotation group of a cube (chiral octahedral group O ≅ S4, order 24).

    Parameters
    ----------
    axes : (3, 3)
        The cube's edge directions as rows.
    center_m : (3,)
    """

    symbol = "O"
    kind = "cube"

    def __init__(self, axes=np.eye(3), center_m=(0.0, 0.0, 0.0)):
        self.frame = _frame_from(axes)
        self.center_m = _vec3(center_m, "center_m")

    def _make(self) -> list:
        import itertools
        out = []
        for perm in itertools.permutations(range(3)):
            for signs in itertools.product((1.0, -1.0), repeat=3):
                p = np.zeros((3, 3))
                for i, j in enumerate(perm):
                    p[i, j] = signs[i]
                if np.linalg.det(p) > 0:
                    r = self.frame @ p @ self.frame.T
                    m = np.eye(4)
                    m[:3, :3] = r
                    m[:3, 3] = self.center_m - r @ self.center_m
                    out.append(m)
        out.sort(key=lambda m: float(np.max(np.abs(m - np.eye(4)))))  # identity first
        return out

    def params(self) -> dict:
        return {"axes": _fl(self.frame.T), "center_m": _fl(self.center_m)}

    @classmethod
    def from_params(cls, d):
        return cls(d["axes"], d["center_m"])


# ----------------------------------------------------------------------------- continuous rotations
class SO2(Group):
    """SO(2): all rotations about the line through ``center_m`` along ``axis``."""

    symbol = "SO(2)"
    finite = False
    kind = "so2"

    def __init__(self, axis=(0.0, 0.0, 1.0), center_m=(0.0, 0.0, 0.0)):
        self.axis = _unit(axis, "axis")
        self.center_m = _vec3(center_m, "center_m")

    def element(self, angle_deg: float) -> np.ndarray:
        return rotation_matrix(self.axis, angle_deg, self.center_m)

    def sample(self, n: int = 16, rng=None) -> tuple:
        if rng is None:
            angles = 360.0 * np.arange(max(int(n), 1)) / max(int(n), 1)
        else:
            angles = np.random.default_rng(rng).uniform(0.0, 360.0, int(n))
        return tuple(self.element(a) for a in angles)

    def distance(self, m) -> float:
        m = np.asarray(m, dtype=np.float64)
        ang = math.degrees(_rotation_angle_about(m, self.axis))
        return float(np.max(np.abs(m - self.element(ang))))

    def params(self) -> dict:
        return {"axis": _fl(self.axis), "center_m": _fl(self.center_m)}

    @classmethod
    def from_params(cls, d):
        return cls(d["axis"], d["center_m"])


class SO3(Group):
    """SO(3): all rotations about ``center_m``."""

    symbol = "SO(3)"
    finite = False
    kind = "so3"

    def __init__(self, center_m=(0.0, 0.0, 0.0)):
        self.center_m = _vec3(center_m, "center_m")

    def element(self, rotation_3x3) -> np.ndarray:
        r = np.asarray(rotation_3x3, dtype=np.float64)
        m = np.eye(4)
        m[:3, :3] = r
        m[:3, 3] = self.center_m - r @ self.center_m
        return m

    def sample(self, n: int = 16, rng=None) -> tuple:
        """``n`` rotations; deterministic (no ``rng``): the rotations taking +z to the
        ``n`` points of a Fibonacci sphere, so an orbit of a point is evenly spread."""
        n = max(int(n), 1)
        if rng is not None:
            q = np.random.default_rng(rng).normal(size=(n, 4))
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            return tuple(self.element(_quat_to_matrix(x)) for x in q)
        k = np.arange(n) + 0.5
        zc = 1.0 - 2.0 * k / n
        phi = math.pi * (1.0 + math.sqrt(5.0)) * k
        out = []
        for z_, p_ in zip(zc, phi):
            th = math.acos(max(-1.0, min(1.0, z_)))
            r = _rotation3(np.array([0.0, 0.0, 1.0]), p_) @ _rotation3(np.array([0.0, 1.0, 0.0]), th)
            out.append(self.element(r))
        return tuple(out)

    def distance(self, m) -> float:
        m = np.asarray(m, dtype=np.float64)
        u, _, vt = np.linalg.svd(m[:3, :3])
        r = u @ vt
        if np.linalg.det(r) < 0:
            u[:, -1] = -u[:, -1]
            r = u @ vt
        return float(np.max(np.abs(m - self.element(r))))

    def params(self) -> dict:
        return {"center_m": _fl(self.center_m)}

    @classmethod
    def from_params(cls, d):
        return cls(d["center_m"])


def _quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# ----------------------------------------------------------------------------- products
class DirectProduct(_Finite):
    """The direct product ``G × H`` of two commuting finite groups (e.g. the two
    reflections of a rectangle, ``Z2 × Z2``); elements ``g h``, order ``|G| |H|``."""

    kind = "product"

    def __init__(self, *factors: Group):
        if len(factors) < 2:
            raise ParameterError("DirectProduct: needs at least two factor groups")
        for f in factors:
            if not f.finite:
                raise ParameterError(f"DirectProduct: factor {f.symbol} is not finite")
        for i, f in enumerate(factors):
            for g in factors[i + 1:]:
                for a in f.elements():
                    for b in g.elements():
                        if np.max(np.abs(a @ b - b @ a)) > 1e-9:
                            raise ParameterError(f"DirectProduct: factors {f.symbol} and {g.symbol} "
                                                 f"do not commute (not a direct product)")
        self.factors = tuple(factors)

    @property
    def symbol(self) -> str:  # type: ignore[override]
        return " × ".join(f.symbol for f in self.factors)

    def _make(self) -> list:
        out = [np.eye(4)]
        for f in self.factors:
            out = [a @ b for a in out for b in f.elements()]
        return out

    def params(self) -> dict:
        return {"factors": [f.to_dict() for f in self.factors]}

    def describe(self) -> str:
        return f"{self.symbol} [DirectProduct: " + " × ".join(f.describe() for f in self.factors) + "]"

    @classmethod
    def from_params(cls, d):
        return cls(*(group_from_dict(f) for f in d["factors"]))


GROUP_TYPES = {c.__name__: c for c in (Identity, Translation, Reflection, HalfTurn, Cyclic,
                                       Dihedral, SO2, SO3, BoxRotations, CubeRotations,
                                       DirectProduct)}


def group_from_dict(d: dict) -> Group:
    """Rebuild a group from :meth:`Group.to_dict`.

    Raises
    ------
    ParameterError
        For an unknown group type or missing parameters.
    """
    if not isinstance(d, dict) or d.get("type") not in GROUP_TYPES:
        raise ParameterError(f"group: unknown group description {str(d)[:80]!r}")
    params = {k: v for k, v in d.items() if k != "type"}
    try:
        return GROUP_TYPES[d["type"]].from_params(params)
    except KeyError as err:
        raise ParameterError(f"group {d['type']}: missing parameter {err}") from None
    except ParameterError:
        raise
    except (TypeError, ValueError, IndexError, AttributeError) as err:
        raise ParameterError(f"group {d['type']}: bad parameters ({type(err).__name__}: {err})") \
            from None
