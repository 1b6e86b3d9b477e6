"""The ``{e}`` element: the point that a wreath product's control groups move.

In the paper an ``{e}`` element is a data point with its perceptual properties:
position, surface normal, colour, grey value, binary value and texture
patch(es), plus the control group(s) that act on it (its parents in the
wreath-product tree).  Everything else goes in the open ``properties`` dict.

Examples
--------
>>> from concepts.groups import Cyclic
>>> e = Element(position=(1.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
>>> moved = e.transformed(Cyclic(4).elements()[1])
>>> [round(v, 12) for v in moved.position]
[0.0, 1.0, 0.0]
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

from perception.errors import ParameterError

__all__ = ["Element"]


def _tuple3(v, name: str) -> Optional[tuple]:
    if v is None:
        return None
    if type(v) is tuple and len(v) == 3 and all(type(x) is float for x in v):
        return v
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ParameterError(f"Element.{name}: expected 3 values, got {np.asarray(v).tolist()}")
    return tuple(a.tolist())


@dataclass(frozen=True)
class Element:
    """One ``{e}`` element.

    Attributes
    ----------
    position : tuple (3,)
        Position in metres (camera frame, or the frame of the tree).
    normal : tuple (3,) or None
        Unit surface normal (towards the camera).
    colour : tuple (3,) or None
        RGB colour, 0-255.
    grey : float or None
        Grey value, 0-255.
    binary : bool or None
        Binary value (e.g. edge / no edge).
    textures : tuple
        Texture patches, each a nested tuple of floats (rows of a small image).
    parents : tuple of str
        Symbols (or labels) of the control groups acting on this element.
    properties : dict
        Any further properties (JSON-safe values).
    """

    position: tuple = (0.0, 0.0, 0.0)
    normal: Optional[tuple] = None
    colour: Optional[tuple] = None
    grey: Optional[float] = None
    binary: Optional[bool] = None
    textures: tuple = ()
    parents: tuple = ()
    properties: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "position", _tuple3(self.position, "position"))
        if self.normal is not None:
            n = _tuple3(self.normal, "normal")
            ln = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
            if ln < 1e-12:
                raise ParameterError("Element.normal: zero-length normal")
            # keep an already unit normal exactly (JSON round trips)
            object.__setattr__(self, "normal", n if abs(ln - 1) <= 1e-12 else tuple(x / ln for x in n))
        if self.colour is not None:
            object.__setattr__(self, "colour", _tuple3(self.colour, "colour"))
        if self.grey is not None:
            object.__setattr__(self, "grey", float(self.grey))
        if self.binary is not None:
            object.__setattr__(self, "binary", bool(self.binary))
        if self.textures:
            object.__setattr__(self, "textures", tuple(
                tuple(tuple(row) for row in np.atleast_2d(np.asarray(t, dtype=np.float64)).tolist())
                for t in self.textures))
        else:
            object.__setattr__(self, "textures", ())
        if type(self.parents) is not tuple or not all(type(p) is str for p in self.parents):
            object.__setattr__(self, "parents", tuple(str(p) for p in self.parents))
        if not isinstance(self.properties, dict):
            raise ParameterError("Element.properties: expected a dict")

    def transformed(self, matrix) -> "Element":
        """The element moved by a 4x4 homogeneous matrix (position and normal)."""
        m = np.asarray(matrix, dtype=np.float64)
        p = m[:3, :3] @ np.asarray(self.position) + m[:3, 3]
        n = None
        if self.normal is not None:
            n = np.linalg.inv(m[:3, :3]).T @ np.asarray(self.normal)
        return replace(self, position=p, normal=n)

    def with_parent(self, symbol: str) -> "Element":
        """A copy with ``symbol`` appended to its control groups."""
        return replace(self, parents=self.parents + (str(symbol),))

    def to_dict(self) -> dict:
        """JSON-safe dict; None fields are left out."""
        d: dict = {"position": list(self.position)}
        for k in ("normal", "colour"):
            v = getattr(self, k)
            if v is not None:
                d[k] = list(v)
        if self.grey is not None:
            d["grey"] = self.grey
        if self.binary is not None:
            d["binary"] = self.binary
        if self.textures:
            d["textures"] = [[list(r) for r in t] for t in self.textures]
        if self.parents:
            d["parents"] = list(self.parents)
        if self.properties:
            d["properties"] = dict(self.properties)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Element":
        if not isinstance(d, dict) or "position" not in d:
            raise ParameterError(f"Element: expected a dict with 'position', got {str(d)[:60]!r}")
        return cls(position=d["position"], normal=d.get("normal"), colour=d.get("colour"),
                   grey=d.get("grey"), binary=d.get("binary"), textures=tuple(d.get("textures", ())),
                   parents=tuple(d.get("parents", ())), properties=dict(d.get("properties", {})))
