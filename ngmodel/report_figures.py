"""Figures of the evaluation report (PNG): t-SNE of the codes, contact maps, reconstructions, retrieval."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

HAND_COLOURS = {"fetch": "#1f77b4", "panda": "#ff7f0e", "barrett": "#2ca02c", "allegro": "#d62728", "human": "#9467bd"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def tsne_figure(path: Path, z_train, z_test, train, test, seed: int = 0) -> Path:
    """t-SNE (Barnes-Hut) of training (dots) and inferred test codes (stars), coloured by hand."""
    from sklearn.manifold import TSNE

    plt = _plt()
    z = np.concatenate([z_train, z_test])
    perplexity = float(min(30, max(2, (len(z) - 1) // 3)))
    emb = TSNE(n_components=2, perplexity=perplexity, method="barnes_hut", random_state=seed, init="pca").fit_transform(z)
    fig, ax = plt.subplots(figsize=(6, 5))
    n = len(z_train)
    for h, name in enumerate(train.hands):
        m = train.hand.numpy() == h
        ax.scatter(emb[:n][m, 0], emb[:n][m, 1], s=14, c=HAND_COLOURS.get(name, "k"), label=f"{name} (train)")
        mt = test.hand.numpy() == h
        ax.scatter(emb[n:][mt, 0], emb[n:][mt, 1], s=90, marker="*", c=HAND_COLOURS.get(name, "k"),
                   edgecolors="k", linewidths=0.5)
    ax.set_title(f"{train.object}: latent codes (t-SNE; stars: inferred test codes)")
    ax.legend(fontsize=7, loc="best")
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def contact_figure(path: Path, module, obj, test, z_test, picks, alpha_m: float) -> Path:
    """Ground-truth vs predicted contact maps on the object points (two views each)."""
    from ngmodel.evaluate import predict_sdf

    plt = _plt()
    pts = obj.points
    fig = plt.figure(figsize=(8, 2.6 * len(picks)))
    for r, k in enumerate(picks):
        gt = test.contact[k].numpy()
        f = predict_sdf(module, z_test[k], pts)
        pred = np.exp(-np.maximum(f[:, 1], 0) * obj.scale_m / alpha_m)
        for c, (vals, name) in enumerate(((gt, "ground truth"), (pred, "from the inferred code"))):
            for v, (elev, azim) in enumerate(((20, 30), (20, 210))):
                ax = fig.add_subplot(len(picks), 4, 4 * r + 2 * c + v + 1, projection="3d")
                ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=vals, cmap="inferno", vmin=0, vmax=1, s=2)
                ax.view_init(elev, azim)
                ax.set_axis_off()
                if v == 0:
                    ax.set_title(f"{test.labels()[k]}: {name}", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def one_per_hand(table, rng: np.random.Generator) -> list[int]:
    """Scene indices into ``table``: one seeded pick per hand, in the table's hand order."""
    hand = table.hand.numpy()
    return [int(rng.choice(np.flatnonzero(hand == h))) for h in range(len(table.hands)) if (hand == h).any()]


def reconstruction_figure(path: Path, module, obj, table, codes, picks, grid: int, cache: dict,
                          source: str = "inferred code") -> Path:
    """One row per scene: ground truth and the marching-cubes object + hand decoded from ``codes[k]``,
    from two opposite cameras; each tile names the scene, so the hands can be told apart."""
    from PIL import Image, ImageDraw

    from ngdata.render import PALETTE, render, save_png
    from ngmodel.evaluate import zero_level_meshes

    def tile(meshes, azim, label):
        im = render(meshes, azim, 25, 240) if meshes else np.full((240, 240, 3), 255, np.uint8)
        im = Image.fromarray(np.ascontiguousarray(im))
        ImageDraw.Draw(im).text((4, 4), label, fill=(0, 0, 0))
        return np.asarray(im)

    rows = []
    for k in picks:
        hname, i = table.hands[int(table.hand[k])], int(table.index[k])
        hd = obj.hand(hname)
        mesh_obj = cache[("obj", obj.name)].mesh.copy()
        mesh_obj.apply_translation(-obj.offset_m)
        mesh_obj.apply_scale(1 / obj.scale_m)
        hm = cache[("hand", hname)].mesh(hd.array("T_base", i), hd.array("q", i))
        hm.apply_translation(-obj.offset_m)
        hm.apply_scale(1 / obj.scale_m)
        rec = zero_level_meshes(module, codes[k], grid)
        pred = [(m, PALETTE["object"] if c == 0 else PALETTE["hand"]) for c, m in enumerate(rec) if m is not None]
        gt = [(mesh_obj, PALETTE["object"]), (hm, PALETTE["hand"])]
        tiles = [tile(gt, 45, f"{hname}/{i}: ground truth"), tile(pred, 45, f"{hname}/{i}: {source}"),
                 tile(gt, 225, ""), tile(pred, 225, "")]
        rows.append(np.concatenate(tiles, axis=1))
    return save_png(np.concatenate(rows, axis=0), path)


def retrieval_figure(path: Path, obj, train, test, z_train, z_test, picks, cache: dict) -> Path:
    """For each query test grasp: the query, its nearest and its farthest training grasp by latent distance."""
    from PIL import Image, ImageDraw

    from ngdata.render import save_png
    from ngdata.sheet import grasp_view

    dz = np.abs(z_test.numpy()[:, None] - z_train.numpy()[None]).sum(-1)
    rows = []
    for k in picks:
        order = np.argsort(dz[k])
        tiles = []
        for tag, (hn, i) in (("query", (test.hands[int(test.hand[k])], int(test.index[k]))),
                             ("nearest", (train.hands[int(train.hand[order[0]])], int(train.index[order[0]]))),
                             ("farthest", (train.hands[int(train.hand[order[-1]])], int(train.index[order[-1]])))):
            hd = obj.hand(hn)
            hand = cache.get(("hand", hn))
            if hand is None:
                from ngdata.hands import load_hand

                hand = cache[("hand", hn)] = load_hand(hn)
            im = Image.fromarray(grasp_view(cache[("obj", obj.name)], hand, hd.array("T_base", i), hd.array("q", i), 220))
            ImageDraw.Draw(im).text((4, 4), f"{tag}: {hn}/{i}", fill=(0, 0, 0))
            tiles.append(np.asarray(im))
        rows.append(np.concatenate(tiles, axis=1))
    return save_png(np.concatenate(rows, axis=0), path)


def make_figures(folder: Path, module, ds, obj, train, test, z_train, z_test, results, conf, cache) -> dict:
    """All figures; a failing figure is logged and skipped, never fails the evaluation."""
    rng = np.random.default_rng(conf.chamfer.seed)
    picks = sorted(rng.choice(len(test), size=min(conf.examples, len(test)), replace=False).tolist())
    alpha_m = float(obj.attrs.get("alpha_m", 0.05))
    jobs = {
        "tsne": lambda: tsne_figure(folder / "tsne.png", z_train.numpy(), z_test.numpy(), train, test),
        "contact_maps": lambda: contact_figure(folder / "contact_maps.png", module, obj, test, z_test, picks, alpha_m),
        # one test grasp of every hand from its inferred code, and one training grasp of every hand
        # from its trained code (the fit the test row starts from)
        "reconstructions": lambda: reconstruction_figure(folder / "reconstructions.png", module, obj, test, z_test,
                                                         one_per_hand(test, np.random.default_rng(conf.chamfer.seed)),
                                                         conf.chamfer.grid, cache),
        "reconstructions_train": lambda: reconstruction_figure(
            folder / "reconstructions_train.png", module, obj, train, z_train,
            one_per_hand(train, np.random.default_rng(conf.chamfer.seed)), conf.chamfer.grid, cache, "trained code"),
        "retrieval": lambda: retrieval_figure(folder / "retrieval.png", obj, train, test, z_train, z_test, picks, cache),
    }
    out = {}
    for name, job in jobs.items():
        try:
            out[name] = str(Path(job()).relative_to(folder.parent))
        except Exception as exc:  # noqa: BLE001 - a figure must not lose the numbers
            log.warning("figure %s not made: %s", name, exc)
    return out


def _tile(obj_mesh, hand, T_base, q, label: str, size: int = 200, direction=None) -> np.ndarray:
    from PIL import Image, ImageDraw

    from ngdata.sheet import grasp_view

    im = Image.fromarray(grasp_view(obj_mesh, hand, T_base, q, size, direction))
    ImageDraw.Draw(im).text((4, 4), label, fill=(0, 0, 0))
    return np.asarray(im)


def transfer_figure(path: Path, obj, test, train, dz: np.ndarray, picks, target: str) -> Path:
    """Each row: a demonstration (test grasp) and its top-1 transfer to every hand, one camera per row."""
    from ngdata.hands import load_hand
    from ngdata.render import save_png
    om = obj.load_object()
    hands = {h: load_hand(h) for h in train.hands}
    rows = []
    for k in picks:
        sh, si = test.hands[int(test.hand[k])], int(test.index[k])
        sd = obj.hand(sh)
        from ngdata.sheet import view_direction

        view = view_direction(hands[sh], sd.array("T_base", si))  # one camera per row: the demo's
        tiles = [_tile(om, hands[sh], sd.array("T_base", si), sd.array("q", si), f"demo {sh}/{si}", direction=view)]
        for t, th in enumerate(train.hands):
            cand = np.flatnonzero(train.hand.numpy() == t)
            j = int(train.index[cand[np.argmin(dz[k, cand])]])
            td = obj.hand(th)
            tiles.append(_tile(om, hands[th], td.array("T_base", j), td.array("q", j), f"-> {th}/{j}", direction=view))
        rows.append(np.concatenate(tiles, axis=1))
    return save_png(np.concatenate(rows, axis=0), path)


def query_figure(path: Path, obj, conf, ranked: list[dict], query: dict | None = None) -> Path:
    """The ranked target-hand grasps of one transfer query, after the query itself where it can be
    drawn: ``query`` {"hand", "T_base", "q", "label"} (a store grasp) or {"mesh", "label"} (a posed
    hand mesh in the object frame)."""
    from PIL import Image, ImageDraw

    from ngdata.hands import load_hand
    from ngdata.render import PALETTE, render, save_png
    om = obj.load_object()
    hand = load_hand(conf.target)
    tiles = []
    if query is not None and "mesh" in query:
        im = Image.fromarray(render([(om.mesh, PALETTE["object"]), (query["mesh"], PALETTE["palm"])], size=200))
        ImageDraw.Draw(im).text((4, 4), query["label"], fill=(0, 0, 0))
        tiles.append(np.asarray(im))
    elif query is not None:
        tiles.append(_tile(om, load_hand(query["hand"]), query["T_base"], query["q"], query["label"]))
    tiles += [_tile(om, hand, np.array(r["T_base"]), np.array(r["q"]),
                    f"#{r['rank']} {conf.target}/{r['index']} d={r['latent_l1']:.2f}") for r in ranked]
    return save_png(np.concatenate(tiles, axis=1), path)


def pose_figure(path: Path, object_points_m: np.ndarray, scenes) -> Path:
    """Per scene ``(trial, observed (N, 3) m, T_true, T_baseline, T_contact or None, outcome)``: the
    observed cloud (black) with the object's points under the true (grey), baseline (blue) and
    with-contact (green) poses, seen from above and from the side, titled with the pick outcome."""
    plt = _plt()
    n = max(len(scenes), 1)
    fig, axes = plt.subplots(n, 2, figsize=(8, 3.6 * n), squeeze=False)
    for row, (k, obs, T_true, T_base, T_contact, outcome) in enumerate(scenes):
        for col, (a, b, name) in enumerate(((0, 1, "top (x, y)"), (0, 2, "side (x, z)"))):
            ax = axes[row, col]
            for T, colour, label in ((T_true, "0.75", "true"), (T_base, "tab:blue", "baseline"),
                                     (T_contact, "tab:green", "with contact")):
                if T is None:  # no reachable grasp: no contact step
                    continue
                p = object_points_m @ T[:3, :3].T + T[:3, 3]
                ax.scatter(p[:, a], p[:, b], s=1, c=colour, label=label, alpha=0.6)
            ax.scatter(obs[:, a], obs[:, b], s=1, c="k", label="observed")
            ax.set_aspect("equal")
            ax.set_title(f"trial {k}, {name}:\n{outcome}" if col == 0 else f"trial {k}, {name}", fontsize=9)
            if row == 0 and col == 0:
                ax.legend(fontsize=7, markerscale=5)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
