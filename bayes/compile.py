"""Compile wreath-product trees into Bayesian networks.

One generic compiler serves every concept: the library's templates
(:mod:`concepts.library`) say what each hypothesis asserts, and the tree
(:mod:`concepts.build`) says what was measured.  The network mirrors the tree::

    object hypothesis O  (states: the object concepts)
     |-- object property nodes   (faces_congruent, dihedral_right, planar, ...)   -- leaves
     `-- face hypothesis F_i     (states: the face concepts; CPD from the object
          |                       templates' ``face_concepts``)
          `-- face property nodes (sides_equal, angles_right, ...; binary holds/not;
               |                   CPD from each face template's ``asserts``)
               `-- leaves         (one per measured fit error in the face's subtree)

Objects whose template gives their faces roles (``face_roles``: a prism's one
parallelogram base in view and its rectangular sides) add a role node
``O_base`` (child of ``O``, parent of every ``F_i``: no base in view, or which face is
the base), so that ``P(F_i | O, O_base)`` is the base's or a side's concept weights and
the object evidence (prism against box) and the faces inform each other.  Its CPD is
the prior of a base being in view with each face weighed by how well its dihedrals
with the adjacent faces fit the base role (``adjacent_right``, see
:meth:`CompiledNetwork.role_weights`).  An object property whose truth depends on the
roles (a template's ``role_asserts``: a prism's dihedrals are right between its base and
a side, not between two sides) is a child of ``O_base`` too, given which faces each
measurement compares (``ObjectEvidence.face_pairs``; :meth:`CompiledNetwork.role_holds`).
With no planar face seen, the ``curved`` leaf is dropped: the face-count node already
holds what it says (:data:`IMPLIED_BY_NO_FACES`).

A property node's CPD is ``P(holds | concept) = 1 - eps`` when the template
asserts the property, ``eps`` when it asserts its negation and a base rate when it
makes no claim.  Each leaf is a binary node whose CPD is the normalised
likelihood of its measured fit error (:mod:`bayes.likelihood`), observed in state
``"observed"``: exactly pgmpy's virtual (likelihood) evidence on the property
node, kept as an explicit node so that the network shows every measurement.

:func:`compile_object` builds a :class:`CompiledNetwork` (plain numpy arrays; a
few hundred microseconds).  :meth:`CompiledNetwork.posterior` scores it by exact
enumeration (message passing on the tree: the network *is* a tree), and
:meth:`CompiledNetwork.to_pgmpy` builds the equivalent pgmpy
``DiscreteBayesianNetwork`` for inspection, export and cross-checking
(:func:`pgmpy_marginals`).  pgmpy is imported only by those two.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Iterable, Mapping, Sequence

import numpy as np

from perception.errors import ParameterError
from concepts.library import ROLE_PROPERTIES
from .likelihood import PROPERTY_MODELS, property_model

__all__ = ["OK_SUFFIX", "FACE_COUNT", "HypothesisSpace", "Leaf", "FaceEvidence", "ObjectEvidence", "CompiledNetwork",
           "Posterior", "compile_object", "compile_evidence", "evidence_from_tree",
           "face_evidence_from_measurements", "pgmpy_marginals", "hypothesis_space",
           "DEFAULT_PARAMS", "to_dot", "describe"]

#: Compiler parameters: ``eps`` = P(holds) when a face template asserts the
#: property's negation (and 1 - eps when a template asserts it);
#: ``eps_not_object`` = the same for object templates' negations, larger because a
#: view may hide what violates the property (a prism seen from where only a
#: base and one side show has right dihedrals); ``base_rate`` = P(holds) when it
#: makes no claim; ``face_smoothing`` = weight given to face concepts that an
#: object template does not list; ``faces_expected`` / ``faces_unexpected`` =
#: P(number of planar faces seen = 0, 1, 2, 3, >= 4) for an object whose template
#: has face concepts (a polyhedron, a cylinder's cap) / has none (a sphere: any
#: planar face is a segmentation artefact); ``face_corrupt`` = prior probability
#: that a face was mis-segmented (merged, cut, leaking), so that its measurements
#: say nothing about its concept; ``corrupt_holds`` = P(holds) of every property of
#: such a face (its measurements are mostly large errors); ``face_count`` =
#: ``{object concept: P(planar faces seen = 0, 1, 2, 3, >= 4)}`` measured for the
#: current perception (``bench/accuracy.py --write-calibration``), overriding the two
#: generic vectors for the concepts it names (None: the generic ones);
#: ``holds_rates`` = ``{object concept: {property: P(holds)}}`` measured the same way
#: for the object properties a template makes no claim about (a prism's dihedrals are
#: right in the views that show one side only), instead of ``base_rate``;
#: ``base_hidden`` = P(no face of the object in view is a base) for objects whose
#: template gives its faces roles (``face_roles``: a prism), the rest being shared
#: evenly by its faces.
DEFAULT_PARAMS: dict = {"face_count": None, "holds_rates": None, "eps": 0.005, "eps_not_object": 0.1, "base_rate": 0.5,
                        "face_smoothing": 0.05, "face_corrupt": 0.3, "corrupt_holds": 0.1,
                        "faces_expected": (0.05, 0.25, 0.35, 0.25, 0.10),
                        "faces_unexpected": (0.85, 0.10, 0.03, 0.015, 0.005),
                        "base_hidden": 0.1}

STATES = ("holds", "not")
#: Hidden per-face node: was the face segmented correctly?
OK_SUFFIX = "_segmented"
OK_STATES = ("ok", "corrupt")
#: Node observing the number of planar faces of the object (its tree's face fibers).
FACE_COUNT = "O_n_faces"
#: Suffix of a holds rate measured where a property compares three or more faces.
MANY = ":many"
#: ... where it compares two faces.
ONE = ":one"
#: Role node: which face of the object, if any, is a base (objects whose template gives
#: its faces roles, a prism); states ``none``, ``F<id>``...
BASE = "O_base"
#: Key of :attr:`ObjectEvidence.face_pairs` that lists the pairs of faces whose planes
#: are parallel: when one is the base, so are the others (pieces of one base).
PARALLEL = "parallel"
LEAF_STATES = ("observed", "other")


# ============================================================================ hypotheses
@dataclass(frozen=True, eq=False)
class HypothesisSpace:
    """The hypotheses of both levels and what each asserts, as CPD arrays.

    Attributes
    ----------
    face_concepts, object_concepts : tuple of str
    face_props, object_props : tuple of str
        Properties mentioned by any template of the level (plus the measured ones).
    face_holds : ndarray (n_face_props, n_face)
        ``P(property holds | face concept)``.
    object_holds : ndarray (n_object_props, n_object)
    face_given_object : ndarray (n_face, n_object)
        ``P(face concept | object concept)``; columns sum to 1.
    face_prior, object_prior : ndarray
        Hypothesis priors (the priors store's posterior predictive).
    """

    face_concepts: tuple
    object_concepts: tuple
    face_props: tuple
    object_props: tuple
    face_holds: np.ndarray
    object_holds: np.ndarray
    face_given_object: np.ndarray
    face_prior: np.ndarray
    object_prior: np.ndarray
    face_asserts: dict = field(default_factory=dict)
    object_asserts: dict = field(default_factory=dict)
    face_count: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    face_prior_ref: np.ndarray | None = None
    face_corrupt: float = 0.0
    corrupt_holds: float = 0.5
    #: ``P(F | O, role)`` (2, n_face, n_object) for the roles (base, side); None: no
    #: object gives its faces roles.  Objects without roles have both equal to
    #: ``face_given_object``.
    face_given_role: np.ndarray | None = None
    #: (n_object,) whether the object's faces have roles
    has_roles: np.ndarray | None = None
    base_hidden: float = 0.1
    #: ``object_holds`` for a measurement over several pairs of faces (``n > 1``: three
    #: or more faces compared), from the ``"<prop>:many"`` holds rates
    object_holds_many: np.ndarray | None = None
    #: the same for a measurement over one pair of faces (``"<prop>:one"``)
    object_holds_one: np.ndarray | None = None
    #: ``{property: (2, n_object)}``: ``P(holds | O)`` of an object property measured
    #: between pairs of faces when every pair compared includes the base (row 0) and when
    #: a pair joins two faces that are not the base (row 1), from the templates'
    #: ``role_asserts``; NaN for objects whose template makes no such claim
    object_role_holds: dict = field(default_factory=dict)

    @property
    def side_right_rate(self) -> np.ndarray:
        """(n_object,) P(a side's adjacent dihedrals are all right) (a view shows one
        side): the object's ``dihedral_right`` rate over all views (0.5 when no template
        names that property)."""
        if "dihedral_right" not in self.object_props:
            return np.full(len(self.object_concepts), 0.5)
        return self.object_holds[self.object_props.index("dihedral_right")]

    def object_holds_for(self, prop: str, leaves=()) -> np.ndarray:
        """``P(prop holds | O)`` (n_object,) for the given leaves of the property: the
        rates measured over several pairs of faces when a leaf compares several, over
        one pair when every leaf compares one pair (two faces), else over all views."""
        i = self.object_props.index(prop)
        ns = [getattr(l, "n", 0) for l in leaves]
        if self.object_holds_many is not None and any(n > 1 for n in ns):
            return self.object_holds_many[i]
        if self.object_holds_one is not None and ns and all(n == 1 for n in ns):
            return self.object_holds_one[i]
        return self.object_holds[i]

    @classmethod
    def from_templates(cls, face_templates: Sequence, object_templates: Sequence,
                       face_prior: Mapping[str, float] | None = None,
                       object_prior: Mapping[str, float] | None = None,
                       params: Mapping | None = None, extra_face_props: Iterable[str] = (),
                       extra_object_props: Iterable[str] = ()) -> "HypothesisSpace":
        """Build the CPD arrays from template objects with ``name``, ``asserts`` and ``face_concepts``.

        Parameters
        ----------
        face_templates, object_templates : sequences of templates
        face_prior, object_prior : mapping concept -> probability, optional
            Hypothesis priors (uniform when omitted); normalised here.
        params : mapping, optional
            Overrides of :data:`DEFAULT_PARAMS`.
        """
        p = {**DEFAULT_PARAMS, **(params or {})}
        eps, base = float(p["eps"]), float(p["base_rate"])
        if not (0 < eps < 0.5) or not (0 < base < 1):
            raise ParameterError(f"compiler eps must be in (0, 0.5) and base_rate in (0, 1), "
                                 f"got eps={eps}, base_rate={base}")
        fc = tuple(t.name for t in face_templates)
        oc = tuple(t.name for t in object_templates)
        fa = {t.name: dict(t.asserts) for t in face_templates}
        oa = {t.name: dict(t.asserts) for t in object_templates}
        fprops = tuple(dict.fromkeys([k for t in face_templates for k in t.asserts]
                                     + list(extra_face_props)))
        oprops = tuple(dict.fromkeys([k for t in object_templates for k in t.asserts]
                                     + list(extra_object_props)))

        def table(props, names, asserts, eps_not, rates=None):
            out = np.full((len(props), len(names)), base)
            for j, n in enumerate(names):
                for i, k in enumerate(props):
                    if k in asserts[n]:
                        out[i, j] = 1 - eps if asserts[n][k] else eps_not
                    elif rates and k in (rates.get(n) or {}):
                        r = float(rates[n][k])
                        if not (np.isfinite(r) and 0.0 <= r <= 1.0):
                            raise ParameterError(f"compiler holds_rates[{n!r}][{k!r}] must be "
                                                 f"a probability, got {r}")
                        out[i, j] = min(max(r, eps), 1 - eps)
            return out
        eps_not_obj = float(p["eps_not_object"])
        if not (0 < eps_not_obj < 0.5):
            raise ParameterError(f"compiler eps_not_object must be in (0, 0.5), got {eps_not_obj}")

        fgo = np.zeros((len(fc), len(oc)))
        smooth = float(p["face_smoothing"])
        for j, t in enumerate(object_templates):
            w = dict(getattr(t, "face_concepts", {}) or {})
            col = np.array([max(float(w.get(f, 0.0)), 0.0) for f in fc])
            if col.sum() <= 0:          # no faces expected: any face is equally (un)likely
                col = np.ones(len(fc))
            col = col / col.sum()
            col = (1 - smooth) * col + smooth / len(fc)
            fgo[:, j] = col

        def prior(names, given):
            if not given:
                return np.full(len(names), 1.0 / len(names))
            v = np.array([max(float(given.get(n, 0.0)), 0.0) for n in names])
            if v.sum() <= 0:
                raise ParameterError(f"hypothesis prior gives no mass to any of {names}")
            v = np.maximum(v, 1e-9)
            return v / v.sum()

        exp_, unexp = (np.asarray(p[k], float) for k in ("faces_expected", "faces_unexpected"))
        if exp_.shape != unexp.shape or exp_.ndim != 1 or np.any(exp_ <= 0) or np.any(unexp <= 0):
            raise ParameterError("compiler faces_expected and faces_unexpected must be positive "
                                 "probability vectors of the same length")
        count = np.stack([exp_ / exp_.sum() if getattr(t, "face_concepts", None) else
                          unexp / unexp.sum() for t in object_templates], axis=1)
        measured = dict(p.get("face_count") or {})
        for j, t in enumerate(object_templates):
            v = measured.get(t.name)
            if v is None:
                continue
            v = np.asarray(v, float)
            if v.shape != (count.shape[0],) or np.any(~np.isfinite(v)) or np.any(v <= 0):
                raise ParameterError(f"compiler face_count[{t.name!r}] must be {count.shape[0]} "
                                     f"positive probabilities, got {v.tolist()}")
            count[:, j] = v / v.sum()
        rho = float(p["face_corrupt"])
        if not (0 <= rho < 1):
            raise ParameterError(f"compiler face_corrupt must be in [0, 1), got {rho}")
        q0 = float(p["base_hidden"])
        if not (0 < q0 < 1):
            raise ParameterError(f"compiler base_hidden must be in (0, 1), got {q0}")
        rates = {str(c): dict(d) for c, d in dict(p.get("holds_rates") or {}).items()}
        ohold = table(oprops, oc, oa, eps_not_obj, rates)
        # rates measured where three or more faces are compared ("<prop>:many"): a
        # prism's dihedrals are all right when a view shows its base and one side,
        # never when it shows three faces
        # ... and where two faces are ("<prop>:one")
        def by(suffix):
            return table(oprops, oc, oa, eps_not_obj,
                         {c: {**{k: v for k, v in d.items() if ":" not in k},
                              **{k[:-len(suffix)]: v for k, v in d.items() if k.endswith(suffix)}}
                          for c, d in rates.items()})
        ohold_many, ohold_one = by(MANY), by(ONE)
        # faces by role: P(F | O, base), P(F | O, side)
        fgr = np.stack([fgo, fgo])
        roles = np.zeros(len(oc), bool)
        for j, t in enumerate(object_templates):
            fr = dict(getattr(t, "face_roles", {}) or {})
            if not fr:
                continue
            if set(fr) != {"base", "side"}:
                raise ParameterError(f"template {t.name!r}: face_roles must name 'base' and "
                                     f"'side', got {sorted(fr)}")
            roles[j] = True
            for r, name in enumerate(("base", "side")):
                col = np.array([max(float(fr[name].get(f, 0.0)), 0.0) for f in fc])
                if col.sum() <= 0:
                    raise ParameterError(f"template {t.name!r}: face_roles[{name!r}] gives "
                                         f"no weight to any of {fc}")
                fgr[r, :, j] = (1 - smooth) * col / col.sum() + smooth / len(fc)
        # object properties whose truth depends on the faces' roles
        role_holds: dict = {}
        for j, t in enumerate(object_templates):
            ra = dict(getattr(t, "role_asserts", {}) or {})
            if ra and not roles[j]:
                raise ParameterError(f"template {t.name!r}: role_asserts need face_roles")
            for prop, d in ra.items():
                if prop not in oprops or set(d) != {"base", "sides"}:
                    raise ParameterError(f"template {t.name!r}: role_asserts[{prop!r}] must be "
                                         f"an object property with 'base' and 'sides', got {d!r}")
                tab = role_holds.setdefault(prop, np.full((2, len(oc)), np.nan))
                tab[:, j] = [1 - eps if d[r] else eps_not_obj for r in ("base", "sides")]
        return cls(fc, oc, fprops, oprops, table(fprops, fc, fa, eps), ohold, fgo,
                   prior(fc, face_prior), prior(oc, object_prior), fa, oa, count, None,
                   rho, float(p["corrupt_holds"]), fgr if roles.any() else None, roles,
                   q0, ohold_many, ohold_one, role_holds)

    def with_priors(self, face_prior=None, object_prior=None,
                    face_prior_ref=None) -> "HypothesisSpace":
        """A copy with other hypothesis priors (mappings concept -> probability).

        ``face_prior_ref`` is the face prior that the templates' ``face_concepts``
        weights already stand for (the default store's); ``P(F | O)`` is tilted by
        ``face_prior / face_prior_ref`` so that only *changes* of the face
        occurrence statistics move it (the weights are not counted twice).
        """
        from dataclasses import replace

        def norm(names, given, old):
            if given is None:
                return old
            v = np.maximum(np.array([float(given.get(n, 0.0)) for n in names]), 1e-9)
            return v / v.sum()
        return replace(self, face_prior=norm(self.face_concepts, face_prior, self.face_prior),
                       object_prior=norm(self.object_concepts, object_prior, self.object_prior),
                       face_prior_ref=norm(self.face_concepts, face_prior_ref, self.face_prior_ref))

    def face_count_state(self, n_faces: int) -> int:
        """State of the face-count node for ``n_faces`` planar faces (the last is ">= K")."""
        return int(min(max(n_faces, 0), self.face_count.shape[0] - 1))

    @property
    def face_count_states(self) -> tuple:
        k = self.face_count.shape[0]
        return tuple(str(i) for i in range(k - 1)) + (f">={k - 1}",)

    def face_prior_given_objects(self) -> np.ndarray:
        """``P(F | O)``: the templates' weights tilted by the face prior's change against
        its reference, ``w_o(f) pi(f) / pi_ref(f)``, normalised; (n_face, n_object)."""
        ref = self.face_prior if self.face_prior_ref is None else self.face_prior_ref
        w = self.face_given_object * (self.face_prior / ref)[:, None]
        return w / w.sum(axis=0, keepdims=True)

    def face_prior_given_roles(self) -> np.ndarray | None:
        """``P(F | O, role)`` (2, n_face, n_object) for the roles (base, side), tilted like
        :meth:`face_prior_given_objects`; None when no object gives its faces roles."""
        if self.face_given_role is None:
            return None
        ref = self.face_prior if self.face_prior_ref is None else self.face_prior_ref
        w = self.face_given_role * (self.face_prior / ref)[None, :, None]
        return w / w.sum(axis=1, keepdims=True)

    @property
    def roles_active(self) -> bool:
        return self.face_given_role is not None and bool(np.any(self.has_roles))


@lru_cache(maxsize=8)
def _library_space(params_key: tuple) -> HypothesisSpace:
    from concepts import library
    params = dict(params_key)
    return HypothesisSpace.from_templates(
        library.templates("face"), library.templates("object"), params=params,
        extra_face_props=[k for k, v in library.PROPERTIES.items() if v.level == "face"
                          and k not in ROLE_PROPS],
        extra_object_props=[k for k, v in library.PROPERTIES.items() if v.level == "object"])


def hypothesis_space(face_prior=None, object_prior=None, params=None,
                     face_prior_ref=None) -> HypothesisSpace:
    """The :class:`HypothesisSpace` of the concept library (cached), with the given priors
    (see :meth:`HypothesisSpace.with_priors` for ``face_prior_ref``)."""
    bad = set(params or {}) - set(DEFAULT_PARAMS)
    if bad:
        raise ParameterError(f"compiler parameter(s) {sorted(bad)} unknown; "
                             f"known: {', '.join(DEFAULT_PARAMS)}")
    def hashable(v):
        if isinstance(v, Mapping):
            return tuple(sorted((str(a), hashable(b)) for a, b in v.items()))
        if isinstance(v, (list, tuple, np.ndarray)):
            return tuple(float(x) for x in np.asarray(v, float).ravel())
        return v
    key = tuple((k, hashable(v)) for k, v in sorted({**DEFAULT_PARAMS, **(params or {})}.items()))
    space = _library_space(key)
    if face_prior is None and object_prior is None and face_prior_ref is None:
        return space
    return space.with_priors(face_prior, object_prior, face_prior_ref)


# ============================================================================ evidence
@dataclass(frozen=True, eq=False)
class Leaf:
    """One measured fit error attached to a property node.

    Attributes
    ----------
    name : str
        Leaf node name in the network.
    prop : str
        Property (measurement key).
    value, sigma : float
        Fit error and its standard uncertainty under "holds" (property's unit).
    n : int
        Number of points or items behind the measurement.
    unit : str
    scale_m : float or None
        Size of the face or object used by relative deviation priors, metres.
    source : str
        Notation or label of the tree node that carried the measurement.
    """

    name: str
    prop: str
    value: float
    sigma: float
    n: int
    unit: str
    scale_m: float | None
    source: str = ""


@dataclass(frozen=True, eq=False)
class FaceEvidence:
    """The leaves measured on one face (its subtree of the object's tree)."""

    id: int
    leaves: tuple
    notation: str = ""


@dataclass(frozen=True, eq=False)
class ObjectEvidence:
    """An object's own leaves and its faces' evidence."""

    id: int
    leaves: tuple
    faces: tuple
    notation: str = ""
    faces_observed: bool = True     # False: the number of planar faces is not known
    #: ``{object property: ((face id, face id), ...)}``: the pairs of faces a measurement
    #: compares (``dihedral_right``), for properties whose truth depends on the roles;
    #: and under :data:`PARALLEL` the pairs of faces whose planes are parallel (they
    #: share the base role: the pieces of a split base)
    face_pairs: Mapping = field(default_factory=dict)


def _own(props) -> tuple:
    """The properties measured on a face's own outline (see :data:`ADJACENT_PROPS`)."""
    return tuple(p for p in props if p not in ADJACENT_PROPS)


@lru_cache(maxsize=1024)
def _safe(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", str(s))


def logsumexp(a, axis=None):
    """``log(sum(exp(a)))`` along ``axis``, stable (numpy only; scipy's is slower on tiny arrays)."""
    a = np.asarray(a, float)
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out.squeeze(axis) if axis is not None else out.reshape(())


def _measurement_fields(m) -> tuple[float, float, int, str]:
    if hasattr(m, "value"):
        return (float(m.value), float(m.sigma), int(getattr(m, "n", 0) or 0),
                str(getattr(m, "unit", "")))
    if isinstance(m, Mapping):
        return (float(m["value"]), float(m["sigma"]), int(m.get("n", 0) or 0),
                str(m.get("unit", "")))
    v, s = m[:2]
    return float(v), float(s), 0, ""


def _leaves(prefix: str, items: Iterable[tuple[str, object, str]], scale_m) -> tuple:
    out, seen = [], {}
    for prop, m, src in items:
        value, sigma, n, unit = _measurement_fields(m)
        if not np.isfinite(value):
            continue          # a measurement that could not be made carries no evidence
        k = seen.get(prop, 0)
        seen[prop] = k + 1
        out.append(Leaf(f"{prefix}{_safe(prop)}_e{k}", prop, abs(value), sigma, n, unit,
                        scale_m, src))
    return tuple(out)


def face_evidence_from_measurements(measurements: Mapping, face_id: int = 0,
                                    scale_m: float | None = None,
                                    notation: str = "") -> FaceEvidence:
    """Face evidence from ``{property: Measurement | (value, sigma) | [several]}``."""
    items = []
    for prop, m in measurements.items():
        ms = m if isinstance(m, (list, tuple)) and m and not isinstance(m[0], (int, float)) else [m]
        items.extend((prop, x, "") for x in ms)
    return FaceEvidence(face_id, _leaves(f"F{face_id}_", items, scale_m), notation)


def _children(node) -> list:
    """Sub-trees of a wreath-product node: its fiber(s) (the control is the node itself)."""
    fib = getattr(node, "fiber", None)
    if fib is None:
        return []
    if isinstance(fib, (list, tuple)):
        return [f for f in fib if hasattr(f, "measurements")]
    return [fib] if hasattr(fib, "measurements") else []


def _walk(node):
    if hasattr(node, "walk"):
        yield from node.walk()
    else:  # pragma: no cover - trees always have walk()
        yield node
        for c in _children(node):
            yield from _walk(c)


def _node_label(node) -> str:
    for attr in ("label", "name"):
        v = getattr(node, attr, None)
        if isinstance(v, str) and v:
            return v
    try:
        return node.notation()
    except Exception:  # pragma: no cover
        return type(node).__name__


def _notation(tree) -> str:
    try:
        return str(tree.notation())
    except Exception:  # pragma: no cover
        return ""


def _levels() -> dict[str, str]:
    try:
        from concepts.library import PROPERTIES
        return {k: v.level for k, v in PROPERTIES.items()}
    except ImportError:  # pragma: no cover - the library is part of the package
        return {}


def _tree_scale_m(tree) -> float | None:
    """Size of a face tree from its attributes: longest side, else the circle's diameter."""
    attrs = getattr(tree, "attrs", {}) or {}
    L = [float(x) for x in attrs.get("side_lengths_m", []) if np.isfinite(x)]
    if L and max(L) > 0:
        return max(L)
    r = getattr(getattr(tree, "control", None), "radius_m", None)
    if isinstance(r, (int, float)) and np.isfinite(r) and r > 0:
        return 2.0 * float(r)
    return None


def _outer_faces(tree) -> list:
    """The outermost nodes marked ``level == "face"`` (a face inside a face is part of it)."""
    out = []

    def rec(node):
        if getattr(node, "level", None) == "face":
            out.append(node)
            return
        for c in _children(node):
            rec(c)
    rec(tree)
    return out


def evidence_from_tree(tree, object_id: int = 0, face_ids: Sequence[int] | None = None,
                       face_scales_m: Sequence[float | None] | None = None,
                       object_scale_m: float | None = None,
                       face_trees: Sequence | None = None) -> ObjectEvidence:
    """Collect the measured fit errors of an object's wreath-product tree.

    The face subtrees are the nodes marked ``level == "face"`` (else the object
    tree's fibers that carry face-level measurements; or ``face_trees`` when
    given); every face-level measurement in
    face subtree ``i`` becomes a leaf of face ``i``; every object-level
    measurement anywhere becomes a leaf of the object.

    Parameters
    ----------
    tree : concepts.wreath.WreathProduct
        The object's tree (:func:`concepts.build.object_tree`).
    object_id : int
    face_ids : sequence of int, optional
        Ids of the faces in the order of the face subtrees (default: each face
        tree's ``attrs["face_id"]``, else its position).
    face_scales_m : sequence or mapping face id -> float, optional
        Size (longest side) of each face, metres, for relative deviation priors
        (default: from the face tree's ``attrs["side_lengths_m"]``).
    object_scale_m : float, optional
        Largest dimension of the object, metres.
    face_trees : sequence of trees, optional
        The face subtrees, when the caller has them already.
    """
    level = _levels()

    def is_face_key(k):
        return level.get(k, "face" if k in _FACE_KEYS else "object") == "face"

    if face_trees is None:
        marked = _outer_faces(tree)
        face_trees = list(marked) or [
            c for c in _children(tree)
            if any(is_face_key(k) for n in _walk(c) for k in n.measurements)]
    faces = []
    for i, ft in enumerate(face_trees):
        attrs = getattr(ft, "attrs", {}) or {}
        if face_ids is not None and i < len(face_ids):
            fid = int(face_ids[i])
        else:
            fid = int(attrs.get("face_id", i))
        if isinstance(face_scales_m, Mapping):
            sc = face_scales_m.get(fid)
        elif face_scales_m is not None and i < len(face_scales_m):
            sc = face_scales_m[i]
        else:
            sc = None
        if sc is None:
            sc = _tree_scale_m(ft)
        items = [(k, m, _node_label(n)) for n in _walk(ft) for k, m in n.measurements.items()
                 if is_face_key(k)]
        if attrs.get("structure") == "polygon":
            # an outline of 3 or 5+ corners (a fragment, or a face that lost or gained
            # corners): its side and corner statistics compare the wrong sides, so only
            # the properties of any outline are evidence
            items = [it for it in items if it[0] in ANY_OUTLINE_PROPS]
        faces.append(FaceEvidence(fid, _leaves(f"F{fid}_", items, sc), _notation(ft)))
    obj_items = [(k, m, _node_label(n)) for n in _walk(tree) for k, m in n.measurements.items()
                 if not is_face_key(k)]
    attrs = getattr(tree, "attrs", {}) or {}
    pairs = {"dihedral_right": tuple((int(a), int(b)) for a, b in attrs["dihedral_pairs"])} \
        if attrs.get("dihedral_pairs") else {}
    if attrs.get("parallel_pairs"):
        pairs[PARALLEL] = tuple((int(a), int(b)) for a, b in attrs["parallel_pairs"])
    return ObjectEvidence(int(object_id), _leaves("O_", obj_items, object_scale_m),
                          tuple(faces), _notation(tree), face_pairs=pairs)


#: Face properties that mean the same for an outline of any number of corners (the
#: others compare the four sides and corners of a quadrilateral).
ANY_OUTLINE_PROPS = frozenset({"sides_straight", "four_corners", "radius_constant", "flat",
                               "side_families_right", "side_families_equal",
                               "sides_equal_adjacent", "adjacent_right"})
#: Face properties measured on the adjacent faces, not on the face's own outline: a
#: mis-segmented face (its hidden "segmented" node) does not corrupt them.
ADJACENT_PROPS = frozenset({"sides_equal_adjacent"})
#: Object properties whose evidence the number of planar faces holds when it is 0: the
#: share of the points on planar faces (``curved``) is then 0 for every object, and what
#: the templates make of it -- a sphere asserts it, the others' rates measure how often
#: they show no planar face -- is what the face-count node says already; with no face
#: seen the leaf is dropped (counted twice, it made a real bottle seen without its cap a
#: sphere).  ``planar`` stays: it tells a curved segment from planar points.
IMPLIED_BY_NO_FACES = frozenset({"curved"})
#: Face properties that tell the face's role in its object (base or side), not its
#: concept: the library's :data:`concepts.library.ROLE_PROPERTIES`.
ROLE_PROPS = frozenset(ROLE_PROPERTIES)

_FACE_KEYS = {"sides_straight", "side_families_right", "side_families_equal", "sides_equal", "opposite_sides_equal", "angles_right",
              "opposite_sides_parallel", "diagonal_axes", "side_axes", "four_corners",
              "radius_constant", "flat", "sides_equal_adjacent", "adjacent_right"}


# ============================================================================ network
@dataclass(frozen=True, eq=False)
class Posterior:
    """Exact posterior of a compiled network.

    Attributes
    ----------
    object : ndarray (n_object,)
        ``P(O | evidence)``.
    faces : ndarray (n_faces, n_face)
        ``P(F_i | evidence)``.
    log_evidence : float
        ``log p(all leaves)`` (likelihoods normalised as in :mod:`bayes.likelihood`).
    object_loglik : ndarray (n_object,)
        ``log p(evidence | O = o)``.
    face_loglik : ndarray (n_faces, n_face)
        ``log p(face i's leaves | F_i = f)``.
    properties : dict
        Node name -> ``P(holds | evidence)`` for every property node.
    base : ndarray (n_faces + 1,)
        ``P(role node | evidence)``: no base in view, or face i the base (``[1.0]``
        when the network has no role node).
    """

    object: np.ndarray
    faces: np.ndarray
    log_evidence: float
    object_loglik: np.ndarray
    face_loglik: np.ndarray
    properties: dict
    base: np.ndarray = field(default_factory=lambda: np.ones(1))


@dataclass(frozen=True, eq=False)
class CompiledNetwork:
    """A compiled object network: structure, CPD arrays and leaf likelihoods.

    Node names: ``O`` (object hypothesis), ``O_<prop>`` (object property),
    ``F<i>`` (face hypothesis of face id ``i``), ``F<i>_<prop>`` (face property),
    and the leaves' names (``..._e<k>``).
    """

    space: HypothesisSpace
    evidence: ObjectEvidence
    leaf_loglik: dict             # leaf name -> ndarray (2,) [log p(e|holds), log p(e|not)]
    object_props: tuple           # property names with object-level leaves
    face_props: tuple             # per face: tuple of property names with leaves
    leaf_tail: dict = field(default_factory=dict)   # leaf name -> P(E >= e | holds)
    #: role evidence: ((face index, Leaf, [log p(e|holds), log p(e|not)]), ...)
    role_leaves: tuple = ()

    # ---------------------------------------------------------------- structure
    @property
    def nodes(self) -> list[str]:
        """All node names, parents before children."""
        out = ["O"] + ([FACE_COUNT] if self.has_face_count else []) + \
            ([BASE] if self.has_roles else []) + [f"O_{_safe(p)}" for p in self.object_props]
        for f, props in zip(self.evidence.faces, self.face_props):
            out.append(f"F{f.id}")
            if self.has_corrupt and _own(props):
                out.append(f"F{f.id}{OK_SUFFIX}")
            out += [f"F{f.id}_{_safe(p)}" for p in props]
        out += list(self.leaf_loglik)
        return out

    @property
    def edges(self) -> list[tuple[str, str]]:
        """Directed edges (parent, child)."""
        e = [("O", FACE_COUNT)] if self.has_face_count else []
        e += [("O", BASE)] if self.has_roles else []
        e += [("O", f"O_{_safe(p)}") for p in self.object_props]
        e += [(BASE, f"O_{_safe(p)}") for p in self.role_props]
        for f, props in zip(self.evidence.faces, self.face_props):
            e.append(("O", f"F{f.id}"))
            if self.has_roles:
                e.append((BASE, f"F{f.id}"))
            e += [(f"F{f.id}", f"F{f.id}_{_safe(p)}") for p in props]
            if self.has_corrupt:
                e += [(f"F{f.id}{OK_SUFFIX}", f"F{f.id}_{_safe(p)}") for p in _own(props)]
        for leaf in self.evidence.leaves:
            e.append((f"O_{_safe(leaf.prop)}", leaf.name))
        for f in self.evidence.faces:
            e += [(f"F{f.id}_{_safe(leaf.prop)}", leaf.name) for leaf in f.leaves]
        return e

    @property
    def has_roles(self) -> bool:
        """Whether the network has the role node (which face, if any, is a base)."""
        return self.space.roles_active and len(self.evidence.faces) > 0

    @property
    def role_props(self) -> tuple:
        """Object properties whose CPD depends on the role node too (a template's
        ``role_asserts``, measured between known pairs of faces)."""
        if not self.has_roles:
            return ()
        return tuple(p for p in self.object_props if p in self.space.object_role_holds
                     and self.evidence.face_pairs.get(p))

    def role_holds(self, prop: str) -> np.ndarray:
        """``P(prop holds | O, O_base)`` (n_faces + 1, n_object) of a :attr:`role_props`
        property: for a template's ``role_asserts``, its "base" rate when every pair of
        faces the measurement compares includes the base face, else (no base in view,
        or a pair of two sides) its "sides" rate; other objects: their usual rate."""
        s = self.space
        usual = s.object_holds_for(prop, [l for l in self.evidence.leaves if l.prop == prop])
        tab = s.object_role_holds[prop]
        pairs = self.evidence.face_pairs.get(prop, ())
        ids = [f.id for f in self.evidence.faces]
        members = self.base_members
        with_base = np.array([False] + [
            all(any(members[1 + k, ids.index(x)] for x in pr if x in ids) for pr in pairs)
            for k in range(len(ids))])
        out = np.where(with_base[:, None], tab[0][None, :], tab[1][None, :])
        return np.where(np.isnan(out), usual[None, :], out)

    @property
    def base_members(self) -> np.ndarray:
        """``(n_faces + 1, n_faces)`` booleans: the faces that play the base role in each
        state of the role node -- none in ``none``; in ``F<k>`` face k and the faces
        parallel to it (:data:`PARALLEL`: the pieces of a base the segmentation split),
        closed over chains of parallel pairs, so every state of one group names the same
        faces."""
        ids = [f.id for f in self.evidence.faces]
        n = len(ids)
        group = np.arange(n)
        idx = {fid: i for i, fid in enumerate(ids)}
        for a, b in self.evidence.face_pairs.get(PARALLEL, ()):
            if a in idx and b in idx and a != b:
                ga, gb = group[idx[a]], group[idx[b]]
                group[group == max(ga, gb)] = min(ga, gb)
        m = np.zeros((n + 1, n), bool)
        m[1:] = group[:, None] == group[None, :]
        return m

    @property
    def base_states(self) -> tuple:
        """States of the role node: no base in view, or the face that is the base."""
        return ("none",) + tuple(f"F{f.id}" for f in self.evidence.faces)

    def role_weights(self) -> np.ndarray:
        """``P(base = none, F_0, ... | O)`` (n_faces + 1, n_object): the role node's CPD.

        Given an object with face roles, no base is in view with probability
        ``base_hidden``; else one face is the base, each in proportion to how well its
        dihedrals with the adjacent faces fit the role (``adjacent_right``: a base is
        perpendicular to every side; a side is too only in a view that shows one side,
        at the object's measured rate ``side_right_rate``).  The dihedrals only say
        *which* face is the base: they compare the faces within an object, not objects
        (``dihedral_right`` does that) nor whether a base is in view, so they are
        normalised over the faces; the faces of a base split into ``g`` parallel pieces
        (:attr:`base_members`) are ``g`` states naming the same faces, each weighted
        ``1/g``.  Objects without roles: ``none`` with probability 1 (their faces are
        alike).
        """
        s = self.space
        n = len(self.evidence.faces)
        no = len(s.object_concepts)
        lw = np.full((n + 1, no), -np.inf)
        lw[0] = 0.0
        if not self.has_roles:
            return np.exp(lw)
        rho = np.zeros((n, no))          # log λ(base) - log λ(side) per face and object
        r = s.side_right_rate
        for i, _leaf, ll in self.role_leaves:
            rho[i] += ll[0] - np.logaddexp(np.log(r) + ll[0], np.log1p(-r) + ll[1])
        # a base split into g parallel pieces is g states that name the same faces: each
        # counts 1/g, so the split base is as likely a priori as an unsplit face
        rho = rho - np.log(self.base_members[1:].sum(axis=1))[:, None]
        roles = s.has_roles
        lw[0, roles] = np.log(s.base_hidden)
        lw[1:, roles] = rho[:, roles] - logsumexp(rho[:, roles], axis=0)[None, :] + \
            np.log1p(-s.base_hidden)
        return np.exp(lw)

    @property
    def has_corrupt(self) -> bool:
        """Whether each face has a hidden "segmented correctly" node."""
        return self.space.face_corrupt > 0

    @property
    def has_face_count(self) -> bool:
        """Whether the network observes the number of planar faces (the tree's face fibers)."""
        return (self.space.face_count.size > 0 and len(self.space.object_concepts) > 1
                and self.evidence.faces_observed)

    @property
    def face_count_observed(self) -> str:
        """The observed state of the face-count node."""
        return self.space.face_count_states[self.space.face_count_state(len(self.evidence.faces))]

    def states(self, node: str) -> tuple:
        if node == "O":
            return self.space.object_concepts
        if node == FACE_COUNT:
            return self.space.face_count_states
        if node.endswith(OK_SUFFIX):
            return OK_STATES
        if node == BASE:
            return self.base_states
        if node in self.leaf_loglik:
            return LEAF_STATES
        if re.fullmatch(r"F\d+", node):
            return self.space.face_concepts
        return STATES

    def leaves(self) -> list[Leaf]:
        return list(self.evidence.leaves) + [l for f in self.evidence.faces for l in f.leaves]

    def leaf_likelihood(self, name: str) -> np.ndarray:
        """``[p(e|holds), p(e|not)]`` of a leaf, scaled so that the larger is 1."""
        ll = self.leaf_loglik[name]
        return np.exp(ll - ll.max())

    def cpd(self, node: str) -> tuple[np.ndarray, list[str]]:
        """The CPD table of ``node`` (rows = its states, columns = parent states) and its parents."""
        s = self.space
        if node == "O":
            return s.object_prior[:, None].copy(), []
        if node == FACE_COUNT:
            return s.face_count.copy(), ["O"]
        if node.endswith(OK_SUFFIX):
            return np.array([[1.0 - s.face_corrupt], [s.face_corrupt]]), []
        if node == BASE:
            return self.role_weights(), ["O"]
        if re.fullmatch(r"F\d+", node):
            if self.has_roles:
                # columns (o, none), (o, F_0), ...: the last parent varies fastest
                i = [f"F{f.id}" for f in self.evidence.faces].index(node)
                fgr = s.face_prior_given_roles()
                k = len(self.base_states)
                members = self.base_members
                cols = [fgr[0 if members[r, i] else 1][:, j] for j in range(len(s.object_concepts))
                        for r in range(k)]
                return np.stack(cols, axis=1), ["O", BASE]
            return s.face_prior_given_objects(), ["O"]
        if node in self.leaf_loglik:
            lik = self.leaf_likelihood(node)
            parent = next(p for p, c in self.edges if c == node)
            return np.vstack([lik, 1.0 - lik]), [parent]
        if node.startswith("O_"):
            prop = self.object_props[[f"O_{_safe(p)}" for p in self.object_props].index(node)]
            if prop in self.role_props:
                # columns (o, none), (o, F_0), ...: the last parent varies fastest
                h = self.role_holds(prop).T.ravel()
                return np.vstack([h, 1 - h]), ["O", BASE]
            h = s.object_holds_for(prop, [l for l in self.evidence.leaves if l.prop == prop])
            return np.vstack([h, 1 - h]), ["O"]
        m = re.fullmatch(r"(F\d+)_(.+)", node)
        if m:
            face = m.group(1)
            i = [f"F{f.id}" for f in self.evidence.faces].index(face)
            props = self.face_props[i]
            prop = props[[_safe(p) for p in props].index(m.group(2))]
            h = s.face_holds[s.face_props.index(prop)]
            if self.has_corrupt and prop not in ADJACENT_PROPS:
                # columns (f, ok), (f, corrupt), ... : the last parent varies fastest
                hh = np.stack([h, np.full_like(h, s.corrupt_holds)], axis=1).ravel()
                return np.vstack([hh, 1 - hh]), [face, face + OK_SUFFIX]
            return np.vstack([h, 1 - h]), [face]
        raise ParameterError(f"no node {node!r} in the network")

    # ---------------------------------------------------------------- inference
    def _prop_loglik(self, leaves: Sequence[Leaf]) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for leaf in leaves:
            out[leaf.prop] = out.get(leaf.prop, 0.0) + self.leaf_loglik[leaf.name]
        return out

    def posterior(self) -> Posterior:
        """Exact posterior by message passing (sum-product on the tree), in log space."""
        s = self.space
        log_fgo = np.log(s.face_prior_given_objects())         # (nf, no)
        # object-level properties (and the number of planar faces)
        o_ll = np.zeros(len(s.object_concepts))
        if self.has_face_count:
            o_ll += np.log(s.face_count[s.face_count_state(len(self.evidence.faces))])
        prop_post: dict[str, float] = {}
        o_msgs = {}
        role_props = self.role_props
        r_msgs = {}     # role-dependent object properties: messages (n_faces + 1, no)
        for prop, lam in self._prop_loglik(self.evidence.leaves).items():
            if prop in role_props:
                h = self.role_holds(prop)
                r_msgs[prop] = (h, lam, np.logaddexp(np.log(h) + lam[0], np.log1p(-h) + lam[1]))
                continue
            h = s.object_holds_for(prop, [l for l in self.evidence.leaves if l.prop == prop])
            msg = np.logaddexp(np.log(h) + lam[0], np.log1p(-h) + lam[1])   # (no,)
            o_msgs[prop] = (h, lam, msg)
            o_ll += msg
        # faces: a mixture of "segmented ok" (the concept's assertions) and "corrupt"
        # (every property at the base rate)
        rho, hb = s.face_corrupt, s.corrupt_holds
        f_ll = np.zeros((len(self.evidence.faces), len(s.face_concepts)))
        f_ok = np.zeros_like(f_ll)          # log p(leaves | f, ok)
        f_bad = np.zeros(len(self.evidence.faces))    # log p(leaves | corrupt)
        f_adj = np.zeros_like(f_ll)         # log p(adjacent faces' leaves | f)
        f_mix = np.zeros_like(f_ll)         # log p(own leaves | f)
        f_msgs = []
        f_own = np.zeros(len(f_ll), bool)   # a face with leaves of its own (not adjacent)
        for i, f in enumerate(self.evidence.faces):
            msgs = {}
            for prop, lam in self._prop_loglik(f.leaves).items():
                h = s.face_holds[s.face_props.index(prop)]
                msg = np.logaddexp(np.log(h) + lam[0], np.log1p(-h) + lam[1])  # (nf,)
                if prop in ADJACENT_PROPS:      # measured on the neighbours: never corrupt
                    msgs[prop] = (h, lam, msg, None)
                    f_adj[i] += msg
                    continue
                bad = float(np.logaddexp(np.log(hb) + lam[0], np.log1p(-hb) + lam[1]))
                msgs[prop] = (h, lam, msg, bad)
                f_ok[i] += msg
                f_bad[i] += bad
            f_msgs.append(msgs)
            f_own[i] = any(b is not None for *_, b in msgs.values())
            if rho > 0 and f_own[i]:
                f_mix[i] = np.logaddexp(np.log1p(-rho) + f_ok[i], np.log(rho) + f_bad[i])
            else:
                f_mix[i] = f_ok[i]
            f_ll[i] = f_mix[i] + f_adj[i]
        # face -> object messages
        n = len(self.evidence.faces)
        if self.has_roles:
            # sum over the role node: no base (every face a side), or face k the base
            fgr = np.log(s.face_prior_given_roles())                       # (2, nf, no)
            mr = logsumexp(fgr[:, None, :, :] + f_ll[None, :, :, None], axis=2)  # (2, n, no)
            with np.errstate(divide="ignore"):
                lw = np.log(self.role_weights())                           # (n + 1, no)
            sides = mr[1].sum(axis=0)
            members = self.base_members                                    # (n + 1, n)
            gain = np.where(members[:, :, None], (mr[0] - mr[1])[None, :, :], 0.0).sum(axis=1)
            terms = lw + sides[None, :] + gain
            for _h, _lam, rm in r_msgs.values():
                terms = terms + rm
            msg_f = logsumexp(terms, axis=0)                               # (no,)
            p_base = np.exp(terms - msg_f[None, :])                        # P(base | o, e)
            p_role = members.T.astype(np.float64) @ p_base     # P(face i in the base role | o, e)
        else:
            fgr = None
            mu = logsumexp(log_fgo[None, :, :] + f_ll[:, :, None], axis=1)  # (n_faces, no)
            msg_f = mu.sum(axis=0)
        log_joint_o = np.log(s.object_prior) + o_ll + msg_f
        log_ev = float(logsumexp(log_joint_o))
        post_o = np.exp(log_joint_o - log_ev)
        # face marginals: sum_o P(o|e) sum_role P(role_i|o,e) P(f|o,role) m_i(f) / mu_i(o,role)
        faces = np.zeros_like(f_ll)
        for i in range(n):
            if fgr is None:
                lw_i = (np.log(np.maximum(post_o, 1e-300)) - mu[i])[None, :] + log_fgo + \
                    f_ll[i][:, None]
                lf = logsumexp(lw_i, axis=1)
                faces[i] = np.exp(lf - logsumexp(lf))
                continue
            pb = p_role[i]
            acc = np.zeros(len(s.face_concepts))
            for r, pr in ((0, pb), (1, 1.0 - pb)):
                cond = np.exp(fgr[r] + f_ll[i][:, None] - mr[r, i][None, :])  # P(f | o, r, e_i)
                acc += cond @ (post_o * pr)
            faces[i] = acc / acc.sum()
        # property marginals
        for prop, (h, lam, msg) in o_msgs.items():
            w = post_o * np.exp(np.log(h) + lam[0] - msg)
            prop_post[f"O_{_safe(prop)}"] = float(w.sum())
        for prop, (h, lam, rm) in r_msgs.items():      # sum over the role node too
            w = p_base * np.exp(np.log(h) + lam[0] - rm) * post_o[None, :]
            prop_post[f"O_{_safe(prop)}"] = float(w.sum())
        p_ok = np.ones(len(self.evidence.faces))
        for i, f in enumerate(self.evidence.faces):
            if rho > 0 and f_own[i]:
                ok_f = np.exp(np.log1p(-rho) + f_ok[i] - f_mix[i])     # P(ok | f, e)
            else:
                ok_f = np.ones(len(s.face_concepts))
            p_ok[i] = float(np.sum(faces[i] * ok_f))
            for prop, (h, lam, msg, bad) in f_msgs[i].items():
                good = np.exp(np.log(h) + lam[0] - msg)
                if bad is None:
                    w = faces[i] * good
                else:
                    worse = float(np.exp(np.log(hb) + lam[0] - bad))
                    w = faces[i] * (ok_f * good + (1 - ok_f) * worse)
                prop_post[f"F{f.id}_{_safe(prop)}"] = float(w.sum())
            if rho > 0 and f_own[i]:
                prop_post[f"F{f.id}{OK_SUFFIX}"] = p_ok[i]
        base = (p_base @ post_o) if self.has_roles else np.ones(1)
        return Posterior(post_o, faces, log_ev, o_ll + msg_f, f_ll, prop_post, base)

    # ---------------------------------------------------------------- pgmpy
    def to_pgmpy(self):
        """The equivalent ``pgmpy.models.DiscreteBayesianNetwork`` (imports pgmpy)."""
        _quiet_pgmpy()
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.models import DiscreteBayesianNetwork
        model = DiscreteBayesianNetwork()
        model.add_nodes_from(self.nodes)
        model.add_edges_from(self.edges)
        cpds = []
        for node in self.nodes:
            table, parents = self.cpd(node)
            card = [len(self.states(p)) for p in parents]
            cpds.append(TabularCPD(node, len(self.states(node)), table,
                                   evidence=parents or None, evidence_card=card or None,
                                   state_names={node: list(self.states(node)),
                                                **{p: list(self.states(p)) for p in parents}}))
        model.add_cpds(*cpds)
        return model

    def virtual_evidence(self) -> list:
        """The leaves as pgmpy virtual evidence on the property nodes (one TabularCPD per node)."""
        _quiet_pgmpy()
        from pgmpy.factors.discrete import TabularCPD
        out = []
        for prefix, leaves in [("O", self.evidence.leaves)] + \
                [(f"F{f.id}", f.leaves) for f in self.evidence.faces]:
            for prop, lam in self._prop_loglik(leaves).items():
                node = f"{prefix}_{_safe(prop)}"
                lik = np.exp(lam - lam.max())
                out.append(TabularCPD(node, 2, lik[:, None], state_names={node: list(STATES)}))
        return out

    def hypothesis_network(self):
        """The network without leaf nodes (their likelihoods go in as virtual evidence)."""
        model = self.to_pgmpy()
        model.remove_nodes_from(list(self.leaf_loglik))
        return model


def _quiet_pgmpy() -> None:
    warnings.filterwarnings("ignore", category=FutureWarning, module=r"pgmpy.*")
    warnings.filterwarnings("ignore", category=UserWarning, module=r"pgmpy.*")
    import pgmpy
    pgmpy.config.set_show_progress(False)


def pgmpy_marginals(net: CompiledNetwork, variables: Sequence[str] | None = None,
                    virtual: bool = False) -> dict[str, np.ndarray]:
    """Posterior marginals by pgmpy's VariableElimination (a fresh engine per query).

    Parameters
    ----------
    net : CompiledNetwork
    variables : sequence of str, optional
        Nodes to query (default: the object and face hypothesis nodes).
    virtual : bool
        False: observe every leaf in state ``"observed"``.  True: drop the leaves and
        pass their likelihoods as ``virtual_evidence`` on the property nodes.
    """
    _quiet_pgmpy()
    from pgmpy.inference import VariableElimination
    if variables is None:
        variables = ["O"] + [f"F{f.id}" for f in net.evidence.faces]
    out = {}
    for v in variables:
        hard = {FACE_COUNT: net.face_count_observed} if net.has_face_count else {}
        if virtual:
            ve = VariableElimination(net.hypothesis_network())
            q = ve.query([v], evidence=hard or None, virtual_evidence=net.virtual_evidence(),
                         show_progress=False)
        else:
            ve = VariableElimination(net.to_pgmpy())
            q = ve.query([v], evidence={**hard, **{l: "observed" for l in net.leaf_loglik}},
                         show_progress=False)
        names = q.state_names[v]
        vals = np.asarray(q.values, float)
        order = [names.index(s) for s in net.states(v)]
        out[v] = vals[order] / vals.sum()
    return out


def compile_evidence(evidence: ObjectEvidence, space: HypothesisSpace,
                     models: Mapping | None = None) -> CompiledNetwork:
    """Compile collected evidence into a :class:`CompiledNetwork`."""
    models = PROPERTY_MODELS if models is None else models
    leaf_ll, leaf_tail = {}, {}
    by_prop: dict[str, list] = {}
    for leaf in list(evidence.leaves) + [l for f in evidence.faces for l in f.leaves]:
        by_prop.setdefault(leaf.prop, []).append(leaf)
    for prop, leaves in by_prop.items():       # one vectorised call per property
        m = property_model(prop, models)
        v = np.array([l.value for l in leaves])
        sg = np.array([l.sigma for l in leaves])
        sc = np.array([l.scale_m if l.scale_m is not None and np.isfinite(l.scale_m) else 0.2
                       for l in leaves])
        ll = m.log_likelihood(v, sg, sc)
        tail = m.tail_probability(v, sg)
        for l, row, t in zip(leaves, ll, tail):
            leaf_ll[l.name] = row
            leaf_tail[l.name] = float(t)
    # the leaves that tell a face's role (base or side) weigh the roles, not the concepts
    role_leaves = tuple((i, l, leaf_ll[l.name]) for i, f in enumerate(evidence.faces)
                        for l in f.leaves if l.prop in ROLE_PROPS) if space.roles_active else ()
    # with no planar face seen, the share of the points on planar faces is 0 whatever the
    # object: the face-count node already holds all that ``planar`` / ``curved`` say
    implied = (IMPLIED_BY_NO_FACES if not evidence.faces and evidence.faces_observed
               and space.face_count.size > 0 and len(space.object_concepts) > 1 else frozenset())
    oprops = tuple(dict.fromkeys(l.prop for l in evidence.leaves if l.prop in space.object_props
                                 and l.prop not in implied))
    fprops = tuple(tuple(dict.fromkeys(l.prop for l in f.leaves if l.prop in space.face_props))
                   for f in evidence.faces)
    # leaves of properties no template mentions carry no information: drop them
    keep = ({l.name for l in evidence.leaves if l.prop in oprops}
            | {l.name for f, ps in zip(evidence.faces, fprops) for l in f.leaves if l.prop in ps})
    if len(keep) != len(leaf_ll):
        evidence = ObjectEvidence(
            evidence.id, tuple(l for l in evidence.leaves if l.name in keep),
            tuple(FaceEvidence(f.id, tuple(l for l in f.leaves if l.name in keep), f.notation)
                  for f in evidence.faces), evidence.notation, evidence.faces_observed,
            evidence.face_pairs)
        leaf_ll = {k: v for k, v in leaf_ll.items() if k in keep}
    return CompiledNetwork(space, evidence, leaf_ll, oprops, fprops, leaf_tail, role_leaves)


def compile_object(tree, space: HypothesisSpace | None = None, models: Mapping | None = None,
                   **evidence_kwargs) -> CompiledNetwork:
    """Compile an object's wreath-product tree into a network (see the module docstring).

    Parameters
    ----------
    tree : concepts.wreath.WreathProduct
    space : HypothesisSpace, optional
        Hypotheses and priors (default: the concept library, uniform priors).
    models : mapping, optional
        Likelihood models per property (:data:`bayes.likelihood.PROPERTY_MODELS`).
    **evidence_kwargs
        Passed to :func:`evidence_from_tree` (``object_id``, ``face_ids``, scales).
    """
    space = hypothesis_space() if space is None else space
    return compile_evidence(evidence_from_tree(tree, **evidence_kwargs), space, models)


# ============================================================================ text
def _dot_quote(s: str) -> str:
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def to_dot(net: CompiledNetwork, posterior: Posterior | None = None) -> str:
    """Graphviz DOT text of a compiled network, with posteriors on the nodes when given."""
    post = posterior
    lines = ["digraph wreath_network {", "  rankdir=TB;",
             '  node [shape=box, style="rounded,filled", fontname="Helvetica", fontsize=10];']
    face_idx = {f"F{f.id}": i for i, f in enumerate(net.evidence.faces)}
    leaves = {l.name: l for l in net.leaves()}
    for n in net.nodes:
        if n == "O":
            label, color = "O: object", "#f4a261"
            if post is not None:
                top = np.argsort(-post.object)[:3]
                label += "".join(f"\n{net.space.object_concepts[j]} {post.object[j]:.3f}"
                                 for j in top)
        elif n in face_idx:
            label, color = f"{n}: face", "#90be6d"
            if post is not None:
                p = post.faces[face_idx[n]]
                label += "".join(f"\n{net.space.face_concepts[j]} {p[j]:.3f}"
                                 for j in np.argsort(-p)[:3])
        elif n == FACE_COUNT:
            label, color = f"planar faces seen = {net.face_count_observed}", "#e0e0e0"
        elif n in leaves:
            l = leaves[n]
            lik = net.leaf_likelihood(n)
            label = (f"{l.prop} = {l.value:.4g} ± {l.sigma:.3g} {l.unit}\n"
                     f"L(holds):L(not) = {lik[0]:.3g}:{lik[1]:.3g}")
            color = "#e0e0e0"
        else:
            label, color = n, "#ffffff"
            if post is not None and n in post.properties:
                what = "ok" if n.endswith(OK_SUFFIX) else "holds"
                label += f"\nP({what}) = {post.properties[n]:.3f}"
        lines.append(f"  {_dot_quote(n)} [label={_dot_quote(label)}, fillcolor={_dot_quote(color)}];")
    for a, b in net.edges:
        lines.append(f"  {_dot_quote(a)} -> {_dot_quote(b)};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def describe(net: CompiledNetwork, posterior: Posterior | None = None) -> str:
    """A readable listing: nodes with states, edges, CPDs, leaf likelihoods, posterior marginals."""
    post = net.posterior() if posterior is None else posterior
    out = [f"network of object {net.evidence.id}: {len(net.nodes)} nodes, {len(net.edges)} edges"
           + (f"  ({net.evidence.notation})" if net.evidence.notation else "")]
    out.append("nodes:")
    for n in net.nodes:
        out.append(f"  {n:<34} states {list(net.states(n))}")
    out.append("edges:")
    out.extend(f"  {a} -> {b}" for a, b in net.edges)
    out.append("CPDs (rows = states, columns = parent states):")
    leaves = {l.name: l for l in net.leaves()}
    for n in net.nodes:
        if n in leaves:
            continue
        table, parents = net.cpd(n)
        cols = [("-",)]
        for par in parents:      # the last parent varies fastest (pgmpy's column order)
            cols = [c + (st,) for c in cols for st in net.states(par)]
        cols = ["/".join(c[1:]) if len(c) > 1 else "-" for c in cols]
        out.append(f"  P({n}" + (f" | {', '.join(parents)})" if parents else ")"))
        out.append("    " + " " * 16 + "".join(f"{c[:11]:>12}" for c in cols))
        for s, row in zip(net.states(n), table):
            out.append(f"    {s[:15]:<16}" + "".join(f"{v:12.4f}" for v in row))
    out.append("evidence (leaves; likelihood of the measured fit error, scaled to max 1):")
    for n, l in leaves.items():
        lik = net.leaf_likelihood(n)
        ll = net.leaf_loglik[n]
        out.append(f"  {n:<30} {l.prop:<24} {l.value:.4g} ± {l.sigma:.3g} {l.unit:<3} n={l.n:<5}"
                   f" L(holds)={lik[0]:.4g} L(not)={lik[1]:.4g}  log LR={ll[0] - ll[1]:+.2f}")
    if net.role_leaves:
        out.append("role evidence (weighs which face is a base, folded into P(O_base | O)):")
        for i, l, ll in net.role_leaves:
            out.append(f"  F{net.evidence.faces[i].id:<3} {l.prop:<24} {l.value:.4g} ± {l.sigma:.3g} "
                       f"{l.unit:<3} n={l.n:<5} log LR(perpendicular)={ll[0] - ll[1]:+.2f}")
    out.append("posterior marginals:")
    out.append("  O: " + ", ".join(f"{c} {p:.4f}" for c, p in
                                   zip(net.space.object_concepts, post.object)))
    if net.has_roles:
        out.append(f"  {BASE}: " + ", ".join(f"{st} {p:.4f}" for st, p in
                                              zip(net.base_states, post.base)))
    for i, f in enumerate(net.evidence.faces):
        out.append(f"  F{f.id}: " + ", ".join(f"{c} {p:.4f}" for c, p in
                                               zip(net.space.face_concepts, post.faces[i])))
    for n, p in post.properties.items():
        if n.endswith(OK_SUFFIX):
            out.append(f"  {n}: ok {p:.4f}, corrupt {1 - p:.4f}")
        else:
            out.append(f"  {n}: holds {p:.4f}, not {1 - p:.4f}")
    out.append("  leaves: observed (evidence)")
    if net.has_face_count:
        out.append(f"  {FACE_COUNT}: observed {net.face_count_observed} planar face(s)")
    return "\n".join(out)
