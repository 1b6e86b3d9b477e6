"""Scores of a compiled network: posteriors, MAP concepts, log Bayes factors, ``unknown``.

:func:`score_network` turns the exact posterior of a
:class:`~bayes.compile.CompiledNetwork` into :class:`ObjectScore` /
:class:`FaceScore` records.  An object is ``unknown`` when no hypothesis
explains its measurements: for every object hypothesis, the fit errors of the
properties it asserts (and, when the compiler does not model mis-segmented
faces, those of the best face concept it allows, per face) are tested against the noise they should show if the hypothesis were true
(a tail probability under the half-normal "holds" distribution, Bonferroni
corrected); when even the best hypothesis has a tail probability below
``alpha`` the object is ``unknown``.  Objects without any measurement are
``unknown`` too.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .compile import CompiledNetwork, Posterior
from .likelihood import PROPERTY_MODELS, property_model

__all__ = ["FaceScore", "ObjectScore", "score_network", "UNKNOWN", "DEFAULT_ALPHA"]

UNKNOWN = "unknown"
#: Goodness-of-fit level below which an object is ``unknown``.
DEFAULT_ALPHA = 1e-6


@dataclass(frozen=True)
class FaceScore:
    """Posterior over the face concepts of one face.

    Attributes
    ----------
    id : int
    concept : str
        MAP face concept.
    probabilities : dict
        Concept -> posterior probability (all face concepts; sums to 1).
    log_bayes_factor : float
        ``log p(face evidence | MAP) - log p(face evidence | runner-up)`` (nats).
    runner_up : str
    """

    id: int
    concept: str
    probabilities: dict
    log_bayes_factor: float
    runner_up: str


@dataclass(frozen=True)
class ObjectScore:
    """Posterior over the object concepts of one object.

    Attributes
    ----------
    id : int
    concept : str
        MAP object concept, or ``"unknown"`` when nothing fits (see module docstring).
    map_concept : str
        MAP concept even when the object is ``unknown``.
    probabilities : dict
        Concept -> posterior probability (all object concepts; sums to 1).
    log_bayes_factor : float
        ``log p(evidence | MAP) - log p(evidence | runner-up)`` (nats).
    runner_up : str
    fit_p : dict
        Concept -> goodness-of-fit tail probability of the evidence under it.
    faces : tuple of FaceScore
    log_evidence : float
    """

    id: int
    concept: str
    map_concept: str
    probabilities: dict
    log_bayes_factor: float
    runner_up: str
    fit_p: dict
    faces: tuple
    log_evidence: float


def _map_and_factor(post: np.ndarray, loglik: np.ndarray, names) -> tuple[str, str, float]:
    order = np.argsort(-post, kind="stable")
    best, second = int(order[0]), int(order[1]) if len(order) > 1 else int(order[0])
    return names[best], names[second], float(loglik[best] - loglik[second])


def _tail(net: CompiledNetwork, leaf, models) -> float:
    t = net.leaf_tail.get(leaf.name)
    if t is None:
        t = float(property_model(leaf.prop, models).tail_probability(leaf.value, leaf.sigma))
    return t


def _fit_p(net: CompiledNetwork, post: Posterior, models: Mapping) -> np.ndarray:
    """Bonferroni-corrected goodness-of-fit tail probability of each object hypothesis."""
    s = net.space
    n_obj = len(s.object_concepts)
    # object-level leaves
    min_p = np.ones(n_obj)
    counts = np.zeros(n_obj)
    for leaf in net.evidence.leaves:
        p = _tail(net, leaf, models)
        if s.object_asserts:
            # what the templates assert, not the rates measured where they make no claim
            # (a cylinder's cap meets a planar patch of its side at 90 deg in 70 % of views)
            asserted = np.array([s.object_asserts.get(c, {}).get(leaf.prop) is True
                                 for c in s.object_concepts])
        else:
            asserted = s.object_holds[s.object_props.index(leaf.prop)] > 0.5 + 1e-9
        min_p = np.where(asserted, np.minimum(min_p, p), min_p)
        counts += asserted
    # faces: the best face concept each object hypothesis allows (unless faces may be
    # mis-segmented: a corrupt face explains any measurement)
    if s.face_corrupt > 0:
        return np.minimum(1.0, min_p * np.maximum(counts, 1))
    fgo = s.face_given_object
    allowed = fgo > 2 * fgo.min(axis=0, keepdims=True)
    allowed |= ~allowed.any(axis=0, keepdims=True)
    for f in net.evidence.faces:
        fp = np.ones(len(s.face_concepts))
        fc = np.zeros(len(s.face_concepts))
        for leaf in f.leaves:
            row = s.face_holds[s.face_props.index(leaf.prop)]
            p = _tail(net, leaf, models)
            asserted = row > 0.5 + 1e-9
            fp = np.where(asserted, np.minimum(fp, p), fp)
            fc += asserted
        fp_corr = np.minimum(1.0, fp * np.maximum(fc, 1))
        for j in range(n_obj):
            best = fp_corr[allowed[:, j]].max()
            min_p[j] = min(min_p[j], best)
            counts[j] += 1
    return np.minimum(1.0, min_p * np.maximum(counts, 1))


def score_network(net: CompiledNetwork, posterior: Posterior | None = None,
                  alpha: float = DEFAULT_ALPHA, models: Mapping | None = None) -> ObjectScore:
    """Score a compiled object network.

    Parameters
    ----------
    net : CompiledNetwork
    posterior : Posterior, optional
        Its exact posterior (computed when omitted).
    alpha : float
        Goodness-of-fit level for ``unknown``.
    models : mapping, optional
        Likelihood models (default :data:`bayes.likelihood.PROPERTY_MODELS`).
    """
    models = PROPERTY_MODELS if models is None else models
    post = net.posterior() if posterior is None else posterior
    s = net.space
    faces = []
    for i, f in enumerate(net.evidence.faces):
        fb, fr, fbf = _map_and_factor(post.faces[i], post.face_loglik[i], s.face_concepts)
        faces.append(FaceScore(f.id, fb, {c: float(v) for c, v in zip(s.face_concepts,
                                                                      post.faces[i])},
                               fbf, fr))
    best, second, lbf = _map_and_factor(post.object, post.object_loglik, s.object_concepts)
    fit = _fit_p(net, post, models)
    n_leaves = len(net.leaf_loglik)
    concept = best
    if n_leaves == 0 or float(fit.max()) < alpha:
        concept = UNKNOWN
    return ObjectScore(net.evidence.id, concept, best,
                       {c: float(v) for c, v in zip(s.object_concepts, post.object)},
                       lbf, second, {c: float(v) for c, v in zip(s.object_concepts, fit)},
                       tuple(faces), post.log_evidence)
