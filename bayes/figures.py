"""Drawings of compiled networks (the only matplotlib user in :mod:`bayes`; imported lazily).

Examples
--------
``wreath inspect scan.png --out net.png`` calls :func:`draw_network`.
"""
from __future__ import annotations

import numpy as np

__all__ = ["draw_network", "network_layout"]


def network_layout(net) -> dict:
    """Layered positions: the object on top; its properties, the face-count node and the
    faces (each beside its "segmented" node) below; face properties; leaves at the bottom.
    Leaves are spread evenly; every other node sits above the middle of its children."""
    children: dict[str, list[str]] = {}
    for a, b in net.edges:
        children.setdefault(a, []).append(b)
    leaves = {l.name for l in net.leaves()}
    pos: dict[str, tuple] = {}
    x = 0.0

    def place_leafy(node, depth):
        nonlocal x
        kids = [c for c in children.get(node, []) if c in leaves]
        xs = []
        for c in kids:
            pos[c] = (x, -3.0)
            xs.append(x)
            x += 1.0
        if not xs:
            xs = [x]
            x += 1.0
        pos[node] = (float(np.mean(xs)), -float(depth))
        return pos[node][0]

    top = []
    for n in net.nodes:
        if n.startswith("O_") and n not in leaves:
            top.append(place_leafy(n, 1 if n == "O_n_faces" else 2))
            if n != "O_n_faces":
                pos[n] = (pos[n][0], -2.0)
    for f in net.evidence.faces:
        face = f"F{f.id}"
        xs = [place_leafy(c, 2) for c in children.get(face, [])]
        fx = float(np.mean(xs)) if xs else (x, x := x + 1.0)[0]
        pos[face] = (fx, -1.0)
        ok = f"{face}_segmented"
        if ok in net.nodes:
            pos[ok] = (fx + 0.8, -1.35)
        top.append(fx)
    pos["O"] = (float(np.mean(top)) if top else 0.0, 0.0)
    return pos


def _label(net, post, node: str) -> str:
    if node == "O":
        p = post.object
        names = net.space.object_concepts
    elif node == "O_n_faces":
        return f"planar faces\nseen: {net.face_count_observed}"
    elif node in net.leaf_loglik:
        leaf = next(l for l in net.leaves() if l.name == node)
        lik = net.leaf_likelihood(node)
        return f"{leaf.prop}\n{leaf.value:.3g}±{leaf.sigma:.2g} {leaf.unit}\nL={lik[0]:.2g}:{lik[1]:.2g}"
    elif node == "O_base":
        ids = ["none"] + [f"F{f.id}" for f in net.evidence.faces]
        top = np.argsort(-post.base)[:2]
        return "base face\n" + "\n".join(f"{ids[j]} {post.base[j]:.2f}" for j in top
                                         if j < len(ids))
    elif node.startswith("F") and node[1:].isdigit():
        i = [f"F{f.id}" for f in net.evidence.faces].index(node)
        p = post.faces[i]
        names = net.space.face_concepts
    else:
        what = "ok" if node.endswith("_segmented") else "holds"
        return (f"{node.split('_', 1)[1]}\n"
                f"P({what})={post.properties.get(node, float('nan')):.2f}")
    top = np.argsort(-p)[:2]
    return f"{node}\n" + "\n".join(f"{names[j]} {p[j]:.2f}" for j in top)


def draw_network(net, posterior, path, dpi: int = 110) -> None:
    """Draw a compiled network with the posterior of every node and write it as a PNG.

    Parameters
    ----------
    net : bayes.compile.CompiledNetwork
    posterior : bayes.compile.Posterior
    path : str or Path
        Output PNG.
    dpi : int
    """
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    import networkx as nx

    g = nx.DiGraph()
    g.add_nodes_from(net.nodes)
    g.add_edges_from(net.edges)
    pos = network_layout(net)
    n_leaves = len(net.leaf_loglik)
    width = max(8.0, 1.3 * max(n_leaves, 6))
    fig, ax = plt.subplots(figsize=(min(width, 60.0), 7.5))
    colors = []
    for n in g.nodes:
        if n == "O":
            colors.append("#f4a261")
        elif n in net.leaf_loglik or n == "O_n_faces":
            colors.append("#d9d9d9")
        elif n.startswith("F") and n[1:].isdigit():
            colors.append("#90be6d")
        else:
            p = posterior.properties.get(n, 0.5)
            colors.append(plt.cm.RdYlGn(p))
    nx.draw_networkx_edges(g, pos, ax=ax, arrows=True, arrowsize=8, edge_color="#777777",
                           node_size=1800)
    nx.draw_networkx_nodes(g, pos, ax=ax, node_color=colors, node_size=1800, edgecolors="k",
                           linewidths=0.5)
    for n, (x, y) in pos.items():
        ax.text(x, y, _label(net, posterior, n), ha="center", va="center", fontsize=5.5)
    ax.set_title(f"object {net.evidence.id}: {net.evidence.notation}", fontsize=9)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
