"""What a query shows: the printed table (:func:`format_ranking`) and the picture, a map with every pose
coloured by its score (``--plot`` of ``python -m keys_rl.query``).

Node positions come from the map when every pose has one (landmarks without a position
sit next to the poses that see them); otherwise a chain of poses is drawn as a snake and
any other graph with a seeded networkx spring layout (networkx is the optional ``graph``
extra; without it every map is drawn as a snake). The figure is drawn on matplotlib's
Agg canvas directly, without changing the global backend.

Example:
    >>> import tempfile
    >>> from keys_rl.query import query
    >>> result = query("examples/apartment.json", "keys", "oracle")
    >>> plot_query(result, tempfile.mkdtemp() + "/keys").suffix  # no extension: a PNG
    '.png'
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from keys_rl.errors import KeysRLError, printable, shorten
from keys_rl.world import SemanticMap

from keys_rl.query.result import QueryResult

__all__ = ["PLOT_FORMATS", "plot_file", "plot_query", "format_ranking"]

#: file types :func:`plot_query` writes, by extension (a name without one gets ``.png``)
PLOT_FORMATS = ("png", "pdf", "svg")


def plot_file(path) -> Path:
    """The file :func:`plot_query` writes for ``path``, checked before any work is done.

    A name without extension gets ``.png``; the extension picks the format
    (:data:`PLOT_FORMATS`). Missing folders are created when the plot is written.

    Raises:
        KeysRLError: an existing folder, an unsupported extension, or a place this process
            cannot write to; the message says how to fix it.

    Example:
        >>> plot_file("out/keys"), plot_file("keys.svg")
        (PosixPath('out/keys.png'), PosixPath('keys.svg'))
    """
    path = Path(path).expanduser()
    if path.is_dir():
        raise KeysRLError(f"plot file {str(path)!r} is a folder. Fix: name a file in it, e.g. {str(path / 'plot.png')!r}.")
    if not path.suffix:
        path = path.with_name(path.name + ".png")
    if path.suffix[1:].lower() not in PLOT_FORMATS:
        raise KeysRLError(f"plot file {str(path)!r} has the extension {path.suffix!r}, which the plot cannot be written "
                          f"as. Fix: end the name with {', '.join('.' + f for f in PLOT_FORMATS)}.")
    folder = next(p for p in path.absolute().parents if p.exists())  # the nearest one that exists
    if not folder.is_dir():
        raise KeysRLError(f"plot file {str(path)!r} cannot be written: {str(folder)!r} is a file, not a folder. "
                          "Fix: choose another place for the plot.")
    try:
        with tempfile.TemporaryFile(dir=folder):  # what the process may write there, also on read-only mounts
            pass
    except OSError as err:
        raise KeysRLError(f"plot file {str(path)!r} cannot be written: creating a file in {str(folder)!r} fails "
                          f"({err.strerror or err}). Fix: choose a place you can write to.") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise KeysRLError(f"plot file {str(path)!r} cannot be written: the file is read-only. "
                          "Fix: choose another name, or make the file writable.")
    return path


def _serpentine(n: int) -> torch.Tensor:
    """Deterministic positions of ``n`` poses along a snake (rows of ``~sqrt(2n)``), in index order."""
    width = max(int(math.ceil(math.sqrt(2 * n))), 1)
    i = torch.arange(n)
    row, col = i // width, i % width
    col = torch.where(row % 2 == 1, width - 1 - col, col)
    return torch.stack([col.double(), -2.0 * row.double()], 1)


def _positions(m: SemanticMap, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, str]:
    """``(pose_xy [P, 2], landmark_xy [L, 2], how)``: the map's positions, else a layout."""
    P, L = m.num_poses, m.num_landmarks
    if m.pose_positions is not None and not torch.isnan(m.pose_positions).any():
        pose_xy, how = m.pose_positions[:, :2].double(), "positions"
    else:
        chain = m.edges.shape[1] == P - 1 and bool((m.edges.sort(0).values == torch.stack(
            [torch.arange(P - 1), torch.arange(1, P)])).all()) if P > 1 else True
        pose_xy, how = None, "serpentine layout (pose chain)"
        if not chain:
            try:
                import networkx as nx  # optional extra (keys_rl[graph]): without it, a serpentine layout

                G = nx.Graph()
                G.add_nodes_from(range(P))
                G.add_edges_from(m.edges.t().tolist())
                pos = nx.spring_layout(G, seed=seed, iterations=200)
                pose_xy = torch.from_numpy(np.array([pos[i] for i in range(P)], dtype=np.float64)) * 10.0
                how = "networkx spring layout"
            except ImportError:
                how = "serpentine layout (networkx missing)"
        if pose_xy is None:
            pose_xy = _serpentine(P)
    lm_xy = torch.full((L, 2), math.nan, dtype=torch.float64)
    if m.landmark_positions is not None and how == "positions":
        lm_xy = m.landmark_positions[:, :2].double().clone()
    missing = torch.isnan(lm_xy).any(1)
    if missing.any():  # next to the poses that see it
        span = float((pose_xy.max(0).values - pose_xy.min(0).values).max()) or 1.0
        lm, pose = m.visibility
        total = torch.zeros(L, 2, dtype=torch.float64).index_add(0, lm, pose_xy[pose])
        count = torch.bincount(lm, minlength=L).double()[:, None]
        centre = torch.where(count > 0, total / count.clamp_min(1), pose_xy.mean(0))
        angle = torch.arange(L, dtype=torch.float64) * 2.399963  # golden angle: neighbours fan out
        offset = 0.04 * span * torch.stack([angle.cos(), angle.sin()], 1)
        lm_xy = torch.where(missing[:, None], centre + offset, lm_xy)
    return pose_xy, lm_xy, how


def plot_query(result: QueryResult, path, *, top: int = 10, label_landmarks: bool | None = None,
               seed: int = 0, dpi: int = 150) -> Path:
    """Draws the map with every pose coloured by its score and writes the picture.

    Pose–pose edges are solid grey lines, visibility links thin dashed lines, landmarks
    orange squares labelled with their class, the ``top`` best poses ringed and numbered
    (positions: the module docstring).

    Args:
        result: a :class:`~keys_rl.query.QueryResult` from :func:`~keys_rl.query.query`.
        path: the file to write (:func:`plot_file`: a PNG unless the extension says
            ``.pdf`` or ``.svg``).
        top: how many best poses to mark.
        label_landmarks: label every landmark (default: when there are at most 60;
            otherwise only those seen from the marked poses).
        seed: seed of the spring layout.
        dpi: resolution.

    Returns:
        The path written.
    """
    path = plot_file(path)
    m = result.map
    pose_xy, lm_xy, how = _positions(m, seed)
    order = result.order()[:top].tolist()
    big = m.num_poses > 200
    fig = Figure(figsize=(11, 8) if not big else (14, 10), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    _draw_graph(ax, m, pose_xy, lm_xy, big)
    _draw_poses(fig, ax, result, pose_xy, order, big)
    _draw_landmarks(ax, m, lm_xy, order, big, label_landmarks)
    _legend(fig, len(order))
    ax.set_aspect("equal" if how == "positions" else "auto", adjustable="datalim")
    ax.autoscale_view()
    ax.margins(0.06)
    if how != "positions":
        ax.set_xticks([])
        ax.set_yticks([])
    elif m.meta.get("units"):
        ax.set_xlabel(f"x [{m.meta['units']}]")
        ax.set_ylabel(f"y [{m.meta['units']}]")
    name = printable(shorten(m.name or Path(str(m.source)).name, 80))  # (a name may be as long as the file)
    status = f" ({result.target_status})" if result.target_status else ""
    ax.set_title(f"Where to look for: {result.target}{status}   policy: {result.policy}\n"
                 f"map: {name}, {m.num_poses} poses, {m.num_landmarks} landmarks; drawn with {how}", fontsize=11)
    fig.tight_layout(rect=(0, 0.035, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _draw_graph(ax, m: SemanticMap, pose_xy: torch.Tensor, lm_xy: torch.Tensor, big: bool) -> None:
    """Visibility links (dashed), pose–pose edges (solid) and, on small maps, the room names."""
    lm, vp = m.visibility
    if lm.numel():
        vis = torch.stack([lm_xy[lm], pose_xy[vp]], 1).numpy()
        ax.add_collection(LineCollection(vis, colors="#d9a05b", linewidths=0.6, linestyles=(0, (3, 3)), alpha=0.55,
                                         zorder=1))
    if m.edges.numel():
        seg = torch.stack([pose_xy[m.edges[0]], pose_xy[m.edges[1]]], 1).numpy()
        ax.add_collection(LineCollection(seg, colors="#8a8a8a", linewidths=1.0 if big else 1.6, zorder=2))
    if m.pose_rooms and any(r is not None for r in m.pose_rooms) and not big:
        for room in m.rooms:
            sel = torch.tensor([r == room for r in m.pose_rooms])
            cx, cy = pose_xy[sel].mean(0).tolist()
            ax.text(cx, cy, room, fontsize=15, color="#b0b0b0", ha="center", va="center", zorder=0,
                    fontweight="bold")


def _score_norm(result: QueryResult, probs: torch.Tensor) -> tuple[Normalize, str]:
    """The colour scale of the scores and its label.

    Oracles: an absolute scale from 0. A learned policy's softmax is either near ``1/P``
    everywhere (untrained) or peaked on a few poses: its colours span its own range, on a
    log scale when that range covers more than a factor 20 (the colour bar gives the values).
    """
    lo, hi = float(probs.min()), float(probs.max())
    label = {"learned": "P(first goal)", "oracle": f"P(pose sees {result.target})",
             "oracle_paper": "max landmark spawn probability", "random": "uniform"}[result.kind]
    if result.kind == "learned" and lo > 0 and hi / lo > 20:
        return LogNorm(vmin=lo, vmax=hi), label + ", log scale"
    if result.kind == "learned":
        return Normalize(vmin=lo, vmax=hi if hi > lo else lo + (abs(lo) * 1e-3 or 1.0)), label
    return Normalize(vmin=0.0, vmax=hi if hi > 0 else 1.0), label


def _draw_poses(fig, ax, result: QueryResult, pose_xy: torch.Tensor, order: list[int], big: bool) -> None:
    """The poses coloured by score with a colour bar, the ``order`` poses ringed and numbered."""
    probs = result.probabilities.double()
    norm, label = _score_norm(result, probs)
    sc = ax.scatter(pose_xy[:, 0], pose_xy[:, 1], c=probs.numpy(), cmap="viridis", norm=norm,
                    s=18 if big else 110, edgecolors="#333333", linewidths=0.3 if big else 0.8, zorder=4)
    cbar = fig.colorbar(sc, ax=ax, fraction=0.035, pad=0.02)
    cbar.set_label(label)
    top_xy = pose_xy[order]
    ax.scatter(top_xy[:, 0], top_xy[:, 1], s=(140 if big else 330), facecolors="none", edgecolors="#d62728",
               linewidths=2.0, zorder=5)
    for r, i in enumerate(order, start=1):
        x, y = pose_xy[i].tolist()
        ax.annotate(f"{r}", (x, y), xytext=(8, 8), textcoords="offset points", fontsize=9, color="#d62728",
                    fontweight="bold", zorder=8, bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.8))


def _draw_landmarks(ax, m: SemanticMap, lm_xy: torch.Tensor, order: list[int], big: bool,
                    label_landmarks: bool | None) -> None:
    """Landmark squares and their class names (all of them, or those the ``order`` poses see)."""
    L = m.num_landmarks
    if not L:
        return
    ax.scatter(lm_xy[:, 0], lm_xy[:, 1], marker="s", s=14 if big else 70, c="#f39c34", edgecolors="#7a4a10",
               linewidths=0.6, zorder=3)
    if label_landmarks is None:
        label_landmarks = L <= 60
    labelled = range(L) if label_landmarks else sorted({j for j, i in m.visibility.t().tolist() if i in set(order)})
    for j in labelled:
        x, y = lm_xy[j].tolist()
        ax.annotate(m.landmark_classes[j], (x, y), xytext=(0, -11), textcoords="offset points", fontsize=8,
                    ha="center", va="top", color="#5a3408", zorder=6,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))


def _legend(fig, marked: int) -> None:
    handles = [
        Line2D([], [], marker="o", ls="", mfc="#3b8bc2", mec="#333333", label="pose (colour: score)"),
        Line2D([], [], marker="s", ls="", mfc="#f39c34", mec="#7a4a10", label="landmark (class)"),
        Line2D([], [], marker="o", ls="", mfc="none", mec="#d62728", mew=2, ms=11, label=f"top {marked} poses"),
        Line2D([], [], color="#8a8a8a", lw=1.6, label="pose–pose edge"),
        Line2D([], [], color="#d9a05b", lw=0.8, ls=(0, (3, 3)), label="visibility"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8, frameon=False)


def _landmark_text(lms: list[dict]) -> str:
    parts = [(str(l["class"]) if str(l["id"]) == str(l["class"]) else f"{l['id']} ({l['class']})")
             + (" [known instance]" if l.get("known_instance") else "") for l in lms]
    return ", ".join(parts) or "-"


def format_ranking(result: QueryResult, rows: list[dict]) -> str:
    """The CLI's table: a header paragraph, then one line per pose."""
    m = result.map
    status = f" ({result.target_status})" if result.target_status else ""
    head = [f"Where to look for: {result.target}{status}; map {printable(shorten(repr(m.name or m.source), 80))}: {m.num_poses} poses, "
            f"{m.num_landmarks} landmarks",
            f"policy {result.policy}: {result.meaning}"]
    pw = max([4, *(len(str(r["pose"])) for r in rows)])
    rw = max([4, *(len(str(r["room"] or "-")) for r in rows)])
    lines = [f"{'rank':>4}  {'pose':<{pw}}  {'probability':>11}  {'room':<{rw}}  landmarks seen"]
    for r in rows:
        lines.append(f"{r['rank']:>4}  {str(r['pose']):<{pw}}  {r['probability']:>11.4f}  "
                     f"{str(r['room'] or '-'):<{rw}}  {_landmark_text(r['landmarks'])}")
    return "\n".join(head + lines)
