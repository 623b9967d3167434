"""Proxy-task pre-training of the policy network (paper: "A Proxy Task for Pre-Training").

The proxy task: on randomly generated maps whose landmarks are drawn uniformly from
the furniture classes *and* the training target classes, predict for a class ``c``
which pose nodes see an instance of ``c``. The loss is binary cross-entropy on the
per-pose logits of the same :class:`GCNPolicyNet` that the navigation task trains
(:class:`keys_rl.objectives.ProxyLoss`).

Recipes of the same task (``conf/proxy/``; the held-out batches that score them are
the same): ``proxy=paper`` (the default), the paper's protocol, draws one class per
minibatch of 16 fresh maps for 3,000 steps; ``proxy=fast_transfer`` draws 32 classes for each
fresh map (``queries_per_map``: the rows of one map share its GCN pass), scores the poses that
see no landmark once with their count as weight (``merge_blank_poses``: the same loss), takes
500 steps at a higher learning rate with weight decay, and saves an exponential average of the
weights (``proxy.weight_decay``, ``proxy.ema``): the same held-out AUC and R-precision in 1/16 of
the time, and its checkpoints fine-tune like ``proxy=paper``'s (figures and commands:
``docs/pretraining.md``).

Why the proxy world has no ontology rules and no hidden model ``P``: the navigation
agent must *learn* where target objects appear near furniture, and its success on
unseen environments and classes is only meaningful if nothing of that spawn model
reached it by another route. Proxy maps place every class uniformly at random in
every room, so the only thing they teach is to read word vectors: "a pose whose
neighbourhood holds a vector like the query's is a positive". Unseen target classes
are never placed (``proxy.classes`` names the sets used).

``python -m keys_rl.pretrain`` (Hydra, ``conf/pretrain.yaml``) writes a checkpoint of the
network that ``python -m keys_rl.train pretrained=<path>`` starts from;
``+experiment=pretrained`` uses :func:`default_checkpoint`, pre-training first if it
does not exist.

Example:
    >>> import torch
    >>> from keys_rl.world import Ontology
    >>> from keys_rl.world import WorldConfig
    >>> onto = Ontology.load("paper")
    >>> maps = proxy_layouts(2, WorldConfig(num_poses=50), onto, torch.Generator().manual_seed(0))
    >>> labels = proxy_labels(maps, torch.tensor([onto.class_id("keys")] * 2))
    >>> labels.shape, bool((labels & ~maps["pose_mask"]).any())
    (torch.Size([2, 550]), False)
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import hydra
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tqdm.auto import tqdm

from keys_rl import keys as K
from keys_rl.store.checkpoint import save_checkpoint
from keys_rl.cli import check_overrides, run_cli
from keys_rl.envs import landmark_edges, poses_seeing
from keys_rl.errors import ConfigError, check_int
from keys_rl.store.jsonio import plain
from keys_rl.nn import build_actor, policy_net
from keys_rl.objectives import ProxyLoss
from keys_rl.compute import Compute
from keys_rl.conf import CONF_DIR
from keys_rl.config_keys import PROXY_LATER
from keys_rl.world import Ontology, WorldConfig, generate_layouts

try:
    import fcntl  # POSIX: concurrent sweep jobs wait for one pre-training instead of each running one
except ImportError:  # Windows: no advisory file locks; jobs of one sweep may then pre-train the same network twice
    fcntl = None

__all__ = ["default_checkpoint", "proxy_classes", "proxy_layouts", "proxy_labels", "proxy_batch",
           "pretrain", "proxy_metrics"]

_SETS = ("furniture", "targets")


def proxy_classes(ontology: Ontology, sets=_SETS) -> torch.Tensor:
    """Class ids placed in proxy maps: ``"furniture"`` and/or ``"targets"`` (never the unseen targets)."""
    sets = list(sets)
    bad = [s for s in sets if s not in _SETS]
    if bad or not sets:
        raise ConfigError("proxy.classes", sets, f"a non-empty list drawn from {list(_SETS)}",
                          "proxy.classes=[furniture,targets]")
    names = [*(ontology.furniture if "furniture" in sets else ()), *(ontology.targets if "targets" in sets else ())]
    return torch.tensor([ontology.class_id(n) for n in names])


def proxy_layouts(n: int, world: WorldConfig, ontology: Ontology, generator: torch.Generator, sets=_SETS) -> TensorDict:
    """Proxy maps: the generator's pose backbone, landmarks of uniformly random proxy classes."""
    classes = proxy_classes(ontology, sets)
    table = (classes[None], torch.tensor([len(classes)]))
    layouts = generate_layouts(n, world, ontology, generator, room_table=table)
    layouts.update(landmark_edges(layouts))
    return layouts


def proxy_labels(layouts: TensorDict, query: torch.Tensor) -> torch.Tensor:
    """``[n, N]`` bool: pose ``i`` of map ``b`` sees a landmark of class ``query[b]``."""
    is_query = (layouts[K.NODE_CLASS] == query[:, None]) & layouts[K.NODE_MASK] & ~layouts[K.POSE_MASK]
    return poses_seeing(layouts, is_query)


def _check_queries_per_map(value, num_classes: int) -> int | None:
    """``proxy.queries_per_map``: None, or an int in ``1..num_classes``; else a :class:`ConfigError`."""
    if value is None:
        return None
    fix = "proxy.queries_per_map=null (one class per minibatch, the paper's protocol) or e.g. 8"
    check_int(value, "proxy.queries_per_map", expected="null or a positive number of query classes per map", fix=fix)
    if value > num_classes:
        raise ConfigError("proxy.queries_per_map", value, f"at most the {num_classes} proxy classes", fix)
    return value


def _check_ema(value) -> float | None:
    """``proxy.ema``: ``None`` (the last weights, the paper) or the decay in ``(0, 1)`` of an average of the weights."""
    if value is not None and not 0 < float(value) < 1:
        raise ConfigError("proxy.ema", value, "null or a decay in (0, 1)", "proxy.ema=0.99")
    return None if value is None else float(value)


def proxy_batch(n: int, world: WorldConfig, ontology: Ontology, generator: torch.Generator, sets=_SETS,
                queries_per_map: int | None = None, merge_blank_poses: bool = False) -> TensorDict:
    r"""One minibatch: ``n`` fresh proxy maps and their query classes (``target``).

    Args:
        n: maps in the minibatch.
        world, ontology, generator, sets: as in :func:`proxy_layouts`.
        queries_per_map: ``None`` (the paper's protocol): one class for the whole
            minibatch, drawn among the proxy classes that occur in it (so every batch has
            positives); batch size ``[n]``. ``k``: ``k`` distinct classes per map, drawn
            uniformly among the classes present in *that* map (absent ones only where fewer
            than ``k`` are present); batch size ``[n * k]``, row ``b * k + j`` holds map ``b``
            with its ``j``-th class. Rows that hold the same map share one GCN pass and the
            node half of the first MLP layer in :class:`~keys_rl.nn.FastGCNPolicyNet`.
        merge_blank_poses: add ``proxy_weight`` ``[B, N]``: the poses of a row that see no
            landmark ("blank", about half of them) are scored once, by the first of them with
            their count as weight (the others get 0); every other pose has weight 1. Exact for a
            one-layer GCN: pose nodes carry the zero vector, so every blank pose embeds as
            :math:`\mathrm{ReLU}(\mathbf{b})`, has the same logit and the label 0, and
            :class:`~keys_rl.objectives.ProxyLoss`'s weighted mean is the mean over all poses.
            Not for deeper GCNs (a blank pose's embedding then depends on poses farther away).

    Example:
        >>> import torch
        >>> from keys_rl.world import Ontology, WorldConfig
        >>> onto, world = Ontology.load("paper"), WorldConfig(num_poses=50, landmarks_min=10, landmarks_max=20)
        >>> td = proxy_batch(2, world, onto, torch.Generator().manual_seed(0), queries_per_map=3)
        >>> td.batch_size, torch.equal(td["node_class"][0], td["node_class"][2]), len(set(td["target"][:3].tolist()))
        (torch.Size([6]), True, 3)
        >>> merged = proxy_batch(2, world, onto, torch.Generator().manual_seed(0), merge_blank_poses=True)
        >>> w = merged["proxy_weight"]
        >>> w.sum(1).tolist(), bool((w > 0).sum() < merged["pose_mask"].sum())  # counts every pose, scores fewer
        ([50.0, 50.0], True)
    """
    maps = proxy_layouts(n, world, ontology, generator, sets)
    classes = proxy_classes(ontology, sets).to(maps.device)
    landmark = maps[K.NODE_MASK] & ~maps[K.POSE_MASK]
    count = torch.zeros(n, len(ontology.classes), dtype=torch.long, device=maps.device).scatter_add_(
        1, maps[K.NODE_CLASS], landmark.long())[:, classes]  # [n, len(classes)] landmarks of each proxy class
    if merge_blank_poses:
        pose = maps[K.POSE_MASK]
        blank = pose & ~poses_seeing(maps, landmark)
        first = blank & (blank.cumsum(1) == 1)
        maps[K.PROXY_WEIGHT] = (pose & ~blank).float() + first * blank.sum(1, keepdim=True).float()
    if queries_per_map is None:
        present = count.sum(0) > 0
        c = classes[present][torch.randint(int(present.sum()), (1,), generator=generator, device=maps.device)]
        query = c.expand(n)
    else:
        per_map = _check_queries_per_map(queries_per_map, len(classes))
        rank = torch.rand(n, len(classes), generator=generator, device=maps.device) + (count > 0)  # present first
        query = classes[rank.topk(per_map, 1).indices].reshape(-1)
        maps = maps[torch.arange(n, device=maps.device).repeat_interleave(per_map)]
    keep = (K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK, *((K.PROXY_WEIGHT,) * merge_blank_poses))
    return TensorDict(
        {**{k: maps[k] for k in keep},
         K.TARGET: query, K.ACTION_MASK: maps[K.POSE_MASK], K.PROXY_LABEL: proxy_labels(maps, query)},
        batch_size=[query.numel()], device=maps.device,
    )


@torch.no_grad()
def proxy_metrics(net, batches: list[TensorDict]) -> dict:
    """Ranking and classification quality of ``net`` on held-out proxy batches.

    ``auc``: ROC AUC over all pose nodes; ``r_precision``: precision among the ``k``
    highest-scored poses, ``k`` = number of positives; ``precision``/``recall`` at
    probability 0.5; ``bce``; ``positives``: fraction of positive poses.
    """
    scores, labels, losses = [], [], []
    for td in batches:
        logits = ProxyLoss.pose_logits(net, td)
        pose = td[K.POSE_MASK]
        scores.append(logits[pose])
        labels.append(td[K.PROXY_LABEL][pose])
        losses.append(torch.nn.functional.binary_cross_entropy_with_logits(logits[pose], labels[-1].float()))
    s, y = torch.cat(scores), torch.cat(labels)
    order = s.argsort()
    ranks = torch.empty_like(s).scatter_(0, order, torch.arange(1, len(s) + 1, dtype=s.dtype))
    npos, nneg = int(y.sum()), int((~y).sum())
    auc = float((ranks[y].sum() - npos * (npos + 1) / 2) / max(npos * nneg, 1))
    pred = s > 0
    tp = int((pred & y).sum())
    top = y[order[-npos:]].float().mean() if npos else torch.tensor(0.0)  # precision at k = #positives
    return {"auc": auc, "r_precision": float(top), "precision": tp / max(int(pred.sum()), 1),
            "recall": tp / max(npos, 1), "bce": float(torch.stack(losses).mean()), "positives": npos / max(len(s), 1)}


def default_checkpoint(cfg) -> Path:
    """Where ``+experiment=pretrained`` looks for (and writes) the pre-trained network.

    One file per vector source, preprocessing, architecture, ontology, proxy world,
    proxy-task settings (``proxy``: its length and a short hash of the settings that change
    the result, so a changed setting never reuses an old checkpoint) and compute mode (its
    name, unless ``fast``), under ``outputs/pretrained/``.
    """
    m, v, e = cfg.model, cfg.vocab, cfg.env
    name = (f"{v.source}-{v.preprocess}_{Path(str(e.ontology)).stem}_{_architecture_tag(m)}"
            f"_mlp{'x'.join(map(str, m.mlp_channels))}_P{e.world.num_poses}_seed{cfg.get('pretrain_seed', 0)}")
    if cfg.get("proxy") is not None:
        name += f"_proxy{_proxy_tag(cfg.proxy)}"
    mode = Compute.from_config(cfg.get("compute")).name
    if mode != "fast":  # fast made the first checkpoints: their location stays; the others differ in the low bits
        name += f"_{mode}"
    return Path(cfg.get("pretrained_dir") or "outputs/pretrained") / name / "policy.pt"


def _architecture_tag(m) -> str:
    """``gcn64`` (``model=gcn``'s layer sizes), or ``pyg-SAGEConv-hetero2x64h1[-<hash of conv_kwargs>]``."""
    if m.get("name", "gcn") == "gcn":
        return f"gcn{'x'.join(map(str, m.gcn_channels))}"
    kwargs = json.dumps(plain(m.conv_kwargs), sort_keys=True)
    return (f"pyg-{m.conv}{'-hetero' if m.hetero else ''}{m.layers}x{m.channels}h{m.heads}"
            + (f"-{hashlib.sha1(kwargs.encode()).hexdigest()[:6]}" if m.conv_kwargs else ""))


def _proxy_tag(proxy) -> str:
    """``<steps>-<hash>`` of the proxy settings that change the pre-trained weights."""
    p = OmegaConf.to_container(proxy, resolve=True) if OmegaConf.is_config(proxy) else dict(proxy)
    keys = ("steps", "batch_size", "lr", "classes")
    settings = {**{k: p.get(k) for k in keys}, "pos_weight": 1.0}  # pos_weight: removed in #31, kept in the hash
    # settings added later count only away from the value that gives the earlier weights, so the paper's
    # protocol keeps the location (and checkpoint) it had before they existed
    settings.update({k: p.get(k) for k, old in PROXY_LATER.items() if p.get(k, old) != old})
    blob = json.dumps(settings, sort_keys=True)
    return f"{p.get('steps')}-{hashlib.sha1(blob.encode()).hexdigest()[:6]}"


def pretrain(cfg) -> dict:
    """Trains the policy network on the proxy task; returns metrics and the checkpoint path.

    Args:
        cfg: the composed ``conf/pretrain.yaml`` (``env``, ``vocab``, ``model``, ``proxy``,
            ``seed``, ``compute``, ``output``).
    """
    # ------------------------------------------------------------------ build
    p = cfg.proxy
    for field in ("steps", "batch_size", "eval_batches", "eval_maps"):
        check_int(p[field], f"proxy.{field}")
    compute = Compute.from_config(cfg.compute)
    compute.configure_process(cfg)
    torch.manual_seed(cfg.seed)
    device = compute.torch_device
    ontology = Ontology.load(cfg.env.ontology)
    world = WorldConfig.from_config(cfg.env.world)
    actor = build_actor(cfg.model, cfg.vocab, ontology, compute).to(device)
    net = policy_net(actor)
    loss_fn = ProxyLoss(actor)
    wd = float(p.weight_decay)  # 0: the paper's Adam; > 0: AdamW's decoupled decay (smaller weights)
    optim = (torch.optim.AdamW(loss_fn.parameters(), lr=p.lr, weight_decay=wd) if wd
             else torch.optim.Adam(loss_fn.parameters(), lr=p.lr))
    params = [t for t in loss_fn.parameters() if t.requires_grad]
    decay = _check_ema(p.ema)
    average = [t.detach().clone() for t in params] if decay is not None else None
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    held_gen = torch.Generator(device=device).manual_seed(cfg.seed + 7_777_777)  # held-out proxy maps
    # held-out minibatches of the paper's protocol whatever the recipe, so every recipe is scored on the same poses
    held = [proxy_batch(p.eval_maps, world, ontology, held_gen, p.classes) for _ in range(p.eval_batches)]
    per_map = _check_queries_per_map(p.queries_per_map, len(proxy_classes(ontology, p.classes)))
    if p.merge_blank_poses and len(net.convs) != 1:
        raise ConfigError("proxy.merge_blank_poses", p.merge_blank_poses,
                          f"false with {len(net.convs)} GCN layers (exact for one layer only)", "proxy.merge_blank_poses=false")
    before = proxy_metrics(net, held)
    # ------------------------------------------------------------------ loop
    curve, t0, cpu0 = [], time.perf_counter(), time.process_time()
    bar = tqdm(range(p.steps), desc="pretrain", disable=not p.progress, mininterval=1.0)
    for step in bar:
        batch = proxy_batch(p.batch_size, world, ontology, gen, p.classes, per_map, bool(p.merge_blank_poses))
        loss = loss_fn(batch)["loss_proxy"]
        optim.zero_grad()
        loss.backward()
        optim.step()
        if average is not None:
            for avg, t in zip(average, params):
                avg.lerp_(t.detach(), 1.0 - decay)
        curve.append(loss.item())
        if step % 50 == 0:
            bar.set_postfix(bce=f"{sum(curve[-50:]) / len(curve[-50:]):.4f}")
    if average is not None:  # the checkpoint holds the averaged weights
        for t, avg in zip(params, average):
            t.data.copy_(avg)
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - cpu0
    # ------------------------------------------------------------------ finish
    after = proxy_metrics(net, held)
    out = Path(cfg.output) if cfg.get("output") else default_checkpoint(cfg)
    metrics = {"before": before, "after": after, "steps": p.steps, "seconds": seconds, "cpu_seconds": cpu_seconds,
               "checkpoint": str(out),
               "loss_curve": curve[:: max(1, len(curve) // 200)]}
    save_checkpoint(out, actor, model_cfg=cfg.model, vocab_cfg=cfg.vocab, ontology=ontology, config=cfg,
                    extra={"kind": "proxy_pretraining", "metrics": {"before": before, "after": after}})
    (out.parent / "pretrain_metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics


def resolve_pretrained(cfg) -> Path | None:
    """The checkpoint a training run starts from: ``cfg.pretrained`` as a path, or ``"auto"``.

    ``"auto"`` (``+experiment=pretrained``) means :func:`default_checkpoint` for the run's
    vectors, architecture and world; it is pre-trained first (the run's ``proxy``,
    ``env``, ``vocab`` and ``model`` settings) if it does not exist yet. A file lock
    makes parallel sweep jobs wait for one pre-training instead of racing.
    """
    value = cfg.get("pretrained")
    if not value:
        return None
    if str(value) != "auto":
        return Path(str(value)).expanduser()
    path = default_checkpoint(cfg)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / ".lock", "w") as lock:
        if fcntl is not None:
            fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.is_file():
            if "proxy" not in cfg:
                raise ConfigError("pretrained", "auto", "a config with a `proxy` section",
                                  "use +experiment=pretrained, which adds it, or pretrained=<checkpoint path>")
            pcfg = OmegaConf.create({
                "seed": int(cfg.get("pretrain_seed", 0)), "compute": cfg.compute, "output": str(path), "env": cfg.env, "vocab": cfg.vocab, "model": cfg.model, "proxy": cfg.proxy,
            })
            print(f"pre-training the policy network first (no checkpoint at {path}) ...", flush=True)
            with torch.random.fork_rng():  # the run's own RNG stream must not depend on who pre-trained
                pretrain(pcfg)
    return path


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="pretrain")
@run_cli
def main(cfg) -> dict:
    """``python -m keys_rl.pretrain`` (``conf/pretrain.yaml``): :func:`pretrain`, then its summary."""
    metrics = pretrain(cfg)
    a, b = metrics["after"], metrics["before"]
    print(f"proxy task on held-out maps: AUC {b['auc']:.3f} -> {a['auc']:.3f}, R-precision {b['r_precision']:.3f} -> "
          f"{a['r_precision']:.3f}, BCE {b['bce']:.4f} -> {a['bce']:.4f} ({metrics['steps']} steps, "
          f"{metrics['seconds']:.0f} s)")
    print(f"checkpoint: {metrics['checkpoint']}")
    return metrics


if __name__ == "__main__":
    check_overrides("pretrain")  # a typo in a key: did-you-mean, exit 2
    main()
