"""Group axioms on data: is a set of transformations a group, and which group do they generate?

The paper's modelling process: transformations found in the data (4x4
homogeneous matrices, e.g. the rotations that map a face's outline onto
itself) are a group under the operator (the matrix product) when they satisfy,
within a tolerance,

* **closure** — every product ``a ∘ b`` is again in the set (or in the group the
  samples are drawn from, for a continuous group given by samples),
* **identity** — the identity is in the set,
* **inverses** — every element is invertible and its inverse is in the set,
* **associativity** — ``(a ∘ b) ∘ c = a ∘ (b ∘ c)``.

:func:`check_group` reports every axiom with its worst error (max-abs matrix
distance); :func:`require_group` raises :class:`~perception.errors.GroupAxiomError`
naming the first failing axiom; :func:`generate_group` closes a set of
generators into the smallest group containing them (breadth-first products,
duplicates merged within the tolerance, a size cap).

Examples
--------
>>> from concepts.groups import Cyclic, rotation_matrix
>>> check_group(Cyclic(4).elements()).is_group
True
>>> r = check_group([rotation_matrix((0, 0, 1), a) for a in (0, 90, 180)])
>>> r.is_group, r.failed
(False, ('closure', 'inverses'))
>>> len(generate_group([rotation_matrix((0, 0, 1), 90)]))
4
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from perception.errors import GroupAxiomError, ParameterError
from concepts.groups import Group, check_matrix

__all__ = ["AxiomReport", "check_group", "require_group", "generate_group", "symmetries_2d",
           "group_symbol", "data_group", "AXIOMS", "DEFAULT_TOL"]

AXIOMS = ("closure", "identity", "inverses", "associativity")
#: Default tolerance: max-abs difference of matrix entries (metres for translations).
DEFAULT_TOL = 1e-6
_SINGULAR_COND = 1e12


@dataclass(frozen=True)
class AxiomReport:
    """Which group axioms a set of transformations satisfies.

    Attributes
    ----------
    is_group : bool
        All four axioms hold within ``tol``.
    failed : tuple of str
        The failing axioms, in the order of :data:`AXIOMS`.
    errors : dict[str, float]
        Worst violation per axiom (max-abs matrix distance; ``inf`` for a
        non-invertible element under ``inverses``).
    worst : dict[str, tuple]
        For each failing axiom, the indices of the elements behind its worst case.
    tol : float
    n : int
        Number of transformations checked.
    """

    is_group: bool
    failed: tuple
    errors: dict
    worst: dict = field(default_factory=dict)
    tol: float = DEFAULT_TOL
    n: int = 0

    def message(self) -> str:
        """One line: the verdict and each failing axiom with its error."""
        if self.is_group:
            return f"{self.n} transformations form a group (tol {self.tol:g})"
        parts = [f"{a} fails by {self.errors[a]:.3g} (elements {self.worst.get(a, ())})"
                 for a in self.failed]
        return f"{self.n} transformations are not a group: " + "; ".join(parts)


def _as_matrices(transforms) -> list:
    ms = list(transforms)
    if not ms:
        raise ParameterError("check_group: transforms is empty")
    return [check_matrix(m, f"transforms[{i}]") for i, m in enumerate(ms)]


def _dist(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)))


def _nearest(stack: np.ndarray, m: np.ndarray) -> float:
    """Distance of ``m`` from the nearest matrix of ``stack`` (K, 4, 4)."""
    return float(np.min(np.max(np.abs(stack - m[None]), axis=(1, 2))))


def check_group(transforms: Sequence, operator: Callable = np.matmul, tol: float = DEFAULT_TOL,
                group: Group | None = None, max_triples: int = 20000) -> AxiomReport:
    """Check the group axioms for a set of 4x4 transformations.

    Parameters
    ----------
    transforms : sequence of (4, 4) arrays
        The candidate elements (e.g. transformations found in the data).
    operator : callable
        The binary operation, ``operator(a, b)``; default the matrix product.
    tol : float
        Tolerance, max-abs difference of matrix entries.
    group : Group, optional
        For samples of a continuous group (ℝ, SO(2), ...): closure, identity and
        inverses are checked against membership in ``group`` (its
        :meth:`~concepts.groups.Group.distance`) rather than in the finite set.
    max_triples : int
        Associativity is checked on all triples up to this many, else on a fixed
        deterministic subset of that size.

    Returns
    -------
    AxiomReport

    Raises
    ------
    ParameterError
        For an empty set, a non-4x4 or non-finite matrix, or ``tol <= 0``.
    """
    if not (isinstance(tol, (int, float)) and tol > 0):
        raise ParameterError(f"check_group: tol must be > 0, got {tol!r}")
    ms = _as_matrices(transforms)
    n = len(ms)
    stack = np.stack(ms)
    eye = np.eye(4)
    errors: dict = {}
    worst: dict = {}

    def member_dist(m):
        return group.distance(m) if group is not None else _nearest(stack, m)

    # closure
    cl, cl_at = 0.0, ()
    products = {}
    for i in range(n):
        for j in range(n):
            p = np.asarray(operator(ms[i], ms[j]), dtype=np.float64)
            products[i, j] = p
            d = member_dist(p)
            if d > cl:
                cl, cl_at = d, (i, j)
    errors["closure"] = cl
    worst["closure"] = cl_at
    # identity: a member e with e∘a = a∘e = a for all a
    if group is not None:
        idd, id_at = group.distance(eye), ()
        idd = max(idd, max(_dist(np.asarray(operator(eye, m)), m) for m in ms))
    else:
        best, id_at = np.inf, ()
        for k in range(n):
            d = max(max(_dist(products[k, j], ms[j]), _dist(products[j, k], ms[j])) for j in range(n))
            if d < best:
                best, id_at = d, (k,)
        idd = float(best)
    errors["identity"] = idd
    worst["identity"] = id_at
    # inverses: every element invertible, its inverse a member
    inv, inv_at = 0.0, ()
    for i, m in enumerate(ms):
        if np.linalg.cond(m) > _SINGULAR_COND:
            inv, inv_at = np.inf, (i,)
            break
        d = member_dist(np.linalg.inv(m))
        if d > inv:
            inv, inv_at = d, (i,)
    errors["inverses"] = float(inv)
    worst["inverses"] = inv_at
    # associativity
    idx = [(i, j, k) for i in range(n) for j in range(n) for k in range(n)] \
        if n ** 3 <= max_triples else None
    if idx is None:
        rng = np.random.default_rng(0)
        idx = [tuple(t) for t in rng.integers(0, n, size=(max_triples, 3))]
    asc, asc_at = 0.0, ()
    for i, j, k in idx:
        left = np.asarray(operator(products[i, j], ms[k]), dtype=np.float64)
        right = np.asarray(operator(ms[i], products[j, k]), dtype=np.float64)
        d = _dist(left, right)
        if d > asc:
            asc, asc_at = d, (i, j, k)
    errors["associativity"] = asc
    worst["associativity"] = asc_at
    failed = tuple(a for a in AXIOMS if not errors[a] <= tol)
    return AxiomReport(is_group=not failed, failed=failed, errors=errors,
                       worst={a: worst[a] for a in failed}, tol=float(tol), n=n)


def require_group(transforms: Sequence, operator: Callable = np.matmul, tol: float = DEFAULT_TOL,
                  group: Group | None = None, name: str = "transforms") -> AxiomReport:
    """Like :func:`check_group` but raise when an axiom fails.

    Raises
    ------
    GroupAxiomError
        Naming the failing axiom(s) and by how much, e.g.
        ``"transforms: closure fails by 1 (elements (1, 2))"``.
    """
    rep = check_group(transforms, operator, tol, group)
    if not rep.is_group:
        parts = [f"{a} fails by {rep.errors[a]:.3g} (elements {rep.worst.get(a, ())})"
                 for a in rep.failed]
        raise GroupAxiomError(f"{name}: not a group within tol {tol:g}: " + "; ".join(parts))
    return rep


def generate_group(generators: Sequence, tol: float = DEFAULT_TOL, max_order: int = 1000,
                   operator: Callable = np.matmul) -> tuple:
    """The smallest group containing ``generators``: closure by breadth-first products.

    Starting from the identity and the generators, every new element is
    multiplied by every generator (and its inverse) until nothing new appears;
    elements within ``tol`` (max-abs) of a known one are merged.

    Parameters
    ----------
    generators : sequence of (4, 4)
    tol : float
    max_order : int
        Size cap: a set of generators of an infinite group (e.g. a rotation by an
        irrational angle, a translation) exceeds it.
    operator : callable

    Returns
    -------
    tuple of ndarray
        The elements, identity first, in breadth-first order.

    Raises
    ------
    GroupAxiomError
        When the closure exceeds ``max_order`` elements, or a generator is not invertible.
    ParameterError
        For malformed matrices.
    """
    gens = _as_matrices(generators)
    for i, g in enumerate(gens):
        if np.linalg.cond(g) > _SINGULAR_COND:
            raise GroupAxiomError(f"generators[{i}]: not invertible, so it generates no group")
    gens = gens + [np.linalg.inv(g) for g in gens]
    buf = np.empty((max_order + 2, 4, 4))
    buf[0] = np.eye(4)
    count = 1
    frontier = [buf[0].copy()]
    while frontier:
        nxt = []
        for a in frontier:
            for g in gens:
                p = np.asarray(operator(a, g), dtype=np.float64)
                if np.min(np.max(np.abs(buf[:count] - p[None]), axis=(1, 2))) <= tol:
                    continue
                buf[count] = p
                count += 1
                nxt.append(p)
                if count > max_order:
                    raise GroupAxiomError(
                        f"generators: closure exceeds max_order={max_order} elements "
                        f"(an infinite or very large group)")
        frontier = nxt
    elems = [buf[i].copy() for i in range(count)]
    return tuple(elems)


# ----------------------------------------------------------------------------- symmetries of data
def _embed2(lin2: np.ndarray, center: np.ndarray) -> np.ndarray:
    """A 2-D linear map about ``center`` as a 4x4 matrix acting on the z = 0 plane."""
    m = np.eye(4)
    m[:2, :2] = lin2
    m[:2, 3] = center - lin2 @ center
    return m


def symmetries_2d(points_2d, tol: float, max_n: int = 8) -> tuple:
    """The rotations and reflections about the centroid that map a 2-D point set
    (e.g. a face's corners) onto itself within ``tol`` (metres).

    Candidates are the rotations by ``360 k / n`` for ``n <= max_n`` and the
    reflections about the axes through the centroid and each point or the midpoint
    of consecutive points (every mirror axis of a polygon is one of those).

    Returns
    -------
    tuple of ndarray
        4x4 matrices acting on the plane ``z = 0`` (the identity first).

    Raises
    ------
    ParameterError
        For fewer than 2 points, non-finite points or ``tol <= 0``.
    """
    p = np.asarray(points_2d, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2 or not np.all(np.isfinite(p)):
        raise ParameterError(f"symmetries_2d: expected finite (N >= 2, 2) points, got {p.shape}")
    if not (isinstance(tol, (int, float, np.floating)) and tol > 0):
        raise ParameterError(f"symmetries_2d: tol must be > 0, got {tol!r}")
    c = p.mean(axis=0)

    def maps_onto(lin):
        q = (p - c) @ lin.T + c
        d = np.linalg.norm(q[:, None, :] - p[None, :, :], axis=2)
        return float(d.min(axis=1).max()) <= tol

    out = [np.eye(4)]
    seen_angles = set()
    # points away from the centroid fall into orbits of size n under a rotation of
    # order n, so n divides their number
    n_off = int(np.sum(np.linalg.norm(p - c, axis=1) > tol))
    for n in range(2, max_n + 1):
        if n_off and n_off % n:
            continue
        for k in range(1, n):
            a = 360.0 * k / n
            key = round(a, 6)
            if key in seen_angles:
                continue
            seen_angles.add(key)
            r = np.radians(a)
            lin = np.array([[np.cos(r), -np.sin(r)], [np.sin(r), np.cos(r)]])
            if maps_onto(lin):
                out.append(_embed2(lin, c))
    mids = (p + np.roll(p, -1, axis=0)) / 2.0
    axes = []
    for q in np.concatenate([p, mids]):
        d = q - c
        if np.linalg.norm(d) < 1e-12:
            continue
        ang = float(np.mod(np.degrees(np.arctan2(d[1], d[0])), 180.0))
        if all(min(abs(ang - b), 180.0 - abs(ang - b)) > 1e-6 for b in axes):
            axes.append(ang)
    for ang in axes:
        r = np.radians(ang)
        u = np.array([np.cos(r), np.sin(r)])
        lin = 2.0 * np.outer(u, u) - np.eye(2)
        if maps_onto(lin):
            out.append(_embed2(lin, c))
    return tuple(out)


def group_symbol(elements) -> str:
    """The name of a finite group of plane isometries: ``{e}``, ``Zn`` (rotations only),
    ``Z2`` for a single mirror, ``Dn`` (n rotations and n mirrors)."""
    ms = np.asarray(elements, dtype=np.float64).reshape(-1, 4, 4)
    rots = int(np.sum(np.linalg.det(ms[:, :3, :3]) > 0))
    mirrors = len(ms) - rots
    if mirrors == 0:
        return "{e}" if rots == 1 else f"Z{rots}"
    if rots == 1 and mirrors == 1:
        return "Z2"
    return f"D{rots}"


def data_group(points_2d, tol: float, max_order: int = 64, check: bool = True) -> tuple:
    """The group generated by the symmetries the data shows, and its name.

    The paper's modelling process: find candidate transformations in the data
    (:func:`symmetries_2d`), close them into a group and check the axioms
    (:func:`check_group`).  Measured mirror axes are a little off, and two mirrors
    at 44.9° would generate an infinite group; so the group is generated from the
    snapped generators — the rotation by 360°/n of the highest order n found, and
    the best-fitting mirror — which close exactly (:func:`generate_group`).

    Parameters
    ----------
    points_2d : (N, 2)
    tol : float
        Tolerance of the mapping of the points onto themselves, metres.
    max_order : int
    check : bool
        Also run :func:`check_group` on the result (costs ~n^3 products).

    Returns
    -------
    (elements, symbol, report) : tuple of ndarray, str, AxiomReport or None

    Examples
    --------
    >>> square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    >>> data_group(square, tol=1e-6)[1]
    'D4'
    >>> data_group([[0, 0], [2, 0], [2, 1], [0, 1]], tol=1e-6)[1]
    'D2'
    >>> data_group([[0, 0], [2, 0], [2.5, 1], [0.5, 1]], tol=1e-6)[1]
    'Z2'
    """
    p = np.asarray(points_2d, dtype=np.float64)
    found = symmetries_2d(p, tol)
    c = p.mean(axis=0)
    rot_angles = [np.degrees(np.arctan2(m[1, 0], m[0, 0])) for m in found[1:]
                  if np.linalg.det(m[:3, :3]) > 0]
    n = 1
    for a in rot_angles:
        k = int(round(360.0 / abs(a))) if abs(a) > 1e-9 else 1
        if k > n and abs(abs(a) - 360.0 / k) < 1e-6:
            n = k
    gens = []
    if n > 1:
        r = np.radians(360.0 / n)
        gens.append(_embed2(np.array([[np.cos(r), -np.sin(r)], [np.sin(r), np.cos(r)]]), c))
    mirrors = [m for m in found if np.linalg.det(m[:3, :3]) < 0]
    if mirrors:
        def err(m):
            q = (p - c) @ m[:2, :2].T + c
            return float(np.linalg.norm(q[:, None, :] - p[None, :, :], axis=2).min(axis=1).max())
        gens.append(min(mirrors, key=err))
    els = generate_group(gens, tol=DEFAULT_TOL, max_order=max_order) if gens else (np.eye(4),)
    return els, group_symbol(els), (check_group(els) if check else None)
