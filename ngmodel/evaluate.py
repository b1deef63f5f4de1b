"""``ngmodel eval``: latent inference for held-out grasps, Chamfer and retrieval tables, figures, report.

Writes into ``out``: ``report.md``, ``index.html`` (the report with its figures), ``results.json``,
``table.csv`` and ``table.tex`` (the layout of the paper's Table 1, with the paper's values
alongside), ``codes_test.pt`` (the inferred codes) and ``fig/*.png``.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from ngmodel.errors import NgModelError
from ngmodel.infer import InferConf, infer_latents
from ngmodel.metrics import chamfer_l1, chamfer_paper, latent_gap, retrieval
from ngmodel.speed import autocast_bf16, tune_allocator

log = logging.getLogger(__name__)


@dataclass
class ChamferConf:
    """``chamfer.*``. The default is the authors' Chamfer script, which produced the published table:
    1,000,000 uniform queries in the unit ball, those with predicted SDF < 1e-4 against the rendered,
    fused clouds, squared nearest distances, both directions summed (x1e-3). ``queries=100000`` is
    the paper appendix's count, ``threshold=0`` the strict inside test."""

    queries: int = 1_000_000  # paper protocol: uniform in the unit ball (batched through the decoder)
    threshold: float = 1e-4  # a query is predicted on or inside where its SDF < threshold
    grid: int = 64  # surface protocol: marching-cubes grid per axis over [-1, 1]^3
    surface_points: int = 20000
    train_scenes_per_hand: int = 3  # training scenes in the train-set table (their trained codes)
    oracle: bool = True  # also score the exact SDFs through the same protocol: a reference row, not a
    # floor (a field that is negative only in a thin shell under the surface scores lower)
    seed: int = 0


@dataclass
class EvalConf:
    """``ngmodel eval checkpoint=PATH``: everything the evaluator does."""

    checkpoint: str = "outputs/train/demo/cracker_box/checkpoints/final.ckpt"  # a .ckpt or a train run folder
    dataset: str | None = None  # default: the store the model was trained on
    out: str | None = None  # default: <run folder>/eval
    split: str = "test"
    infer: InferConf = field(default_factory=InferConf)
    chamfer: ChamferConf = field(default_factory=ChamferConf)
    ks: list[int] = field(default_factory=lambda: [1, 3, 5, 10])
    contact_m: float = 0.005  # an object point is in contact where the hand surface is within this (metres)
    contact_radius_m: float = 0.01  # decoded and true contact points match within this (precision / recall)
    codes: str | None = None  # codes_test.pt (or its eval folder) of an earlier evaluation of the same
    # checkpoint and split: reuse its inferred codes instead of inferring again
    figures: bool = True
    examples: int = 3  # test grasps shown in the reconstruction / contact / retrieval figures
    device: str = "auto"  # where inference and the decoder's SDF queries run: auto (a CUDA GPU where
    # there is one, else the CPU) | cpu | cuda | cuda:N


def resolve_device(name: str) -> torch.device:
    """``device`` resolved; a CUDA device where none is present is refused in one line."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise NgModelError(f"device={name!r}: use auto, cpu or cuda[:N]") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise NgModelError(f"device={name}: this machine has no CUDA GPU (use device=cpu or auto)")
    return dev


def load_inferred_codes(path: str, labels: list[str]) -> tuple[torch.Tensor, dict, InferConf]:
    """Codes (T, d), inference record and settings saved by an earlier evaluation (``codes_test.pt``,
    or the folder holding it); refused where its scenes are not ``labels``."""
    p = Path(path)
    if p.is_dir():
        p = p / "codes_test.pt"
    if not p.exists():
        raise NgModelError(f"codes={path}: no codes_test.pt there")
    saved = read_torch_file(p, "codes")
    if list(saved.get("labels", [])) != list(labels):
        raise NgModelError(f"codes={path}: its {len(saved.get('labels', []))} scenes are not this split's "
                           f"{len(labels)} scenes (another checkpoint, store or split)")
    if "infer" not in saved:
        raise NgModelError(f"codes={path}: written before the inference settings were saved with the codes; "
                           "evaluate again without codes=")
    return saved["codes"], saved.get("record", {"final": {}}), InferConf(**saved["infer"])


def _not_regular(q: Path) -> str | None:
    """What is wrong with ``q`` where a checkpoint file is expected (None: a regular file, or nothing
    there): a folder, a broken symlink, a device, a pipe or a socket."""
    import stat

    link = f", a symlink to {os.readlink(q)}" if q.is_symlink() else ""
    if q.is_symlink() and not q.exists():
        return f"{q} is a broken symlink (to {os.readlink(q)}, which does not exist)"
    if not q.exists():
        return None
    if q.is_dir():
        return f"{q} is a folder, not a checkpoint file" + (f" ({link[2:]})" if link else "")
    if q.is_file():
        return None
    mode = q.stat().st_mode
    kind = ("a character device" if stat.S_ISCHR(mode) else "a block device" if stat.S_ISBLK(mode)
            else "a named pipe" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a file")
    return f"{q} is not a regular file ({kind}{link})"


def resolve_checkpoint(path: str) -> Path:
    """The checkpoint file a ``checkpoint=`` names: a ``.ckpt`` file, a training run folder (its
    ``checkpoints/final.ckpt``, else ``checkpoints/last.ckpt`` of an unfinished run) or its ``checkpoints``
    folder. Anything else is refused with one line naming the path (and what is wrong with it: a folder,
    a device, a broken symlink where the checkpoint file should be)."""
    p = Path(path)
    if not p.exists() and not p.is_symlink():
        raise NgModelError(f"checkpoint={path}: not a checkpoint: no such file or folder")
    if p.is_dir():
        for sub in ("checkpoints/final.ckpt", "final.ckpt", "checkpoints/last.ckpt", "last.ckpt"):
            if wrong := _not_regular(p / sub):
                raise NgModelError(f"checkpoint={path}: not a checkpoint: {wrong}")
            if (p / sub).is_file():
                if sub.endswith("last.ckpt"):
                    log.warning("checkpoint=%s: no final.ckpt (training did not finish): using %s", path, p / sub)
                return p / sub
        raise NgModelError(f"checkpoint={path}: not a checkpoint: a folder without checkpoints/final.ckpt "
                           "or last.ckpt (not a training run folder)")
    if wrong := _not_regular(p):
        raise NgModelError(f"checkpoint={path}: not a checkpoint: {wrong}")
    if p.stat().st_size == 0:
        raise NgModelError(f"checkpoint={path}: not a checkpoint: an empty file")
    return p


#: What ``torch.load`` raises on a file that is not a torch file (random bytes, text, truncated).
_UNREADABLE = (EOFError, RuntimeError, ValueError, UnicodeDecodeError, AttributeError, ImportError, IndexError,
               KeyError, TypeError)

#: What each kind of file a setting names is, in the refusals (``what`` of :func:`read_torch_file`).
_KIND = {"checkpoint": "a checkpoint of `ngmodel train`", "resume": "a checkpoint of `ngmodel train`",
         "codes": "a codes file of `ngmodel eval`"}

#: Where torch's message says it refused a global (a class, a function) of the pickle under ``weights_only``.
_WEIGHTS_ONLY_REFUSAL = "Weights only load failed"

#: Longest reason quoted from torch (its first sentence; a longer one is cut at a word, with "...").
_REASON_CHARS = 200


def _reason(exc: BaseException) -> str:
    """The first sentence of ``exc``'s message (never cut inside a word; "..." where shortened)."""
    text = str(exc).strip()
    line = text.splitlines()[0].strip() if text else type(exc).__name__
    for stop in (". ", "! ", "? "):
        if stop in line:
            line = line[: line.index(stop) + 1]
    if len(line) > _REASON_CHARS:
        line = line[:_REASON_CHARS].rsplit(" ", 1)[0].rstrip(",;:") + " ..."
    return line


def _unreadable(what: str, path, exc: BaseException) -> NgModelError:
    """The refusal of a file torch cannot read under ``weights_only`` (one line naming the path)."""
    import zipfile

    text = str(exc)
    kind = _KIND.get(what, f"a {what}")
    if _WEIGHTS_ONLY_REFUSAL in text:
        return NgModelError(f"{what}={path}: not {kind}: it holds Python objects {kind.split(' of ')[0]} does not "
                            "(refused: loading would run code)")
    if isinstance(exc, zipfile.BadZipFile) or "zip archive" in text or "central directory" in text:
        return NgModelError(f"{what}={path}: not {kind}: truncated or damaged (not a complete zip archive)")
    if isinstance(exc, EOFError) or "truncated" in text.lower():
        return NgModelError(f"{what}={path}: not {kind}: truncated or damaged (it ends too early)")
    return NgModelError(f"{what}={path}: not {kind}: torch cannot read it ({_reason(exc)})")


def torch_load(path) -> object:
    """``torch.load`` of a file a user names, on the CPU and with ``weights_only=True``: tensors and plain
    data only, so that a pickled callable (whose loading would run code) is refused, not run."""
    return torch.load(path, map_location="cpu", weights_only=True)


def read_torch_file(path: str | Path, what: str = "checkpoint") -> dict:
    """``torch.load`` of a file a setting names (on the CPU, ``weights_only``), refusing one that is not a
    saved dict (random bytes, text, an empty or truncated file, one holding Python objects beyond tensors
    and plain data) with one line naming the path."""
    import pickle
    import zipfile

    p = Path(path)
    if p.is_dir():
        raise NgModelError(f"{what}={path}: not {_KIND.get(what, 'a ' + what)}: a folder")
    try:
        obj = torch_load(p)
    except (pickle.UnpicklingError, zipfile.BadZipFile, *_UNREADABLE) as exc:
        raise _unreadable(what, path, exc) from None
    except OSError as exc:
        if exc.filename is not None and exc.errno is not None and exc.errno != errno.EINVAL:
            raise  # the OS's own reason for that file (permission denied, ...), named by the CLI boundary
        # a truncated zip: torch's reader fails with "[Errno 22] Invalid argument" and no file name
        raise NgModelError(f"{what}={path}: not {_KIND.get(what, 'a ' + what)}: truncated or damaged "
                           "(not a complete zip archive)") from None
    if not isinstance(obj, dict):
        raise NgModelError(f"{what}={path}: not {_KIND.get(what, 'a ' + what)}: it holds a {type(obj).__name__}, "
                           "not a saved dict")
    return obj


def load_model(path: Path):
    """The trained module of a checkpoint file; a file that is not a checkpoint of ``ngmodel train``
    (another torch file, random bytes, text, truncated) is refused with one line naming it."""
    import pickle
    import zipfile

    from ngmodel.module import NeuralGrasps

    try:
        module = NeuralGrasps.load_from_checkpoint(str(path), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, zipfile.BadZipFile, OSError, *_UNREADABLE) as exc:
        ck = read_torch_file(path, "checkpoint")  # refuses a file torch cannot read
        hp = ck.get("hyper_parameters")
        if "state_dict" not in ck or not isinstance(hp, dict) or "conf" not in hp:
            keys = ", ".join(map(str, list(ck)[:8])) or "none"
            raise NgModelError(f"checkpoint={path}: not a checkpoint of `ngmodel train` (no state_dict and "
                               f"hyper_parameters; its keys: {keys})") from None
        raise NgModelError(f"checkpoint={path}: not a usable checkpoint: its weights do not fit the model its "
                           f"settings describe ({type(exc).__name__}: {_reason(exc)})") from None
    check_finite_weights(module, path)
    module.eval()
    return module


def check_finite_weights(module, path) -> None:
    """A checkpoint whose weights hold NaN or infinity (a diverged training run) predicts nothing usable:
    refused, naming the first such tensor."""
    for name, t in module.state_dict().items():
        if torch.is_tensor(t) and t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise NgModelError(f"checkpoint={path}: not a usable checkpoint: {name} holds {bad} non-finite "
                               f"(NaN or infinite) of its {t.numel()} values (did the training diverge?)")


def check_model_matches(module, ds, object_name: str, train_labels: list[str], path) -> None:
    """A checkpoint trained on another object, store or split layout is refused, naming the mismatch."""
    hp = module.hparams
    if hp.get("object") != object_name or object_name not in ds.objects:
        raise NgModelError(f"{path}: trained on object {hp.get('object')!r}; the store {ds.path} holds "
                           f"{', '.join(ds.objects)}")
    key = ds.attrs.get("build_key")
    if hp.get("dataset_build_key") not in (None, key):
        raise NgModelError(f"{path}: trained on a store with build_key {hp.get('dataset_build_key')}, this store has "
                           f"{key} (another dataset)")
    if list(hp.get("labels") or []) != train_labels:
        raise NgModelError(f"{path}: its {len(hp.get('labels') or [])} training scenes differ from the store's "
                           f"{len(train_labels)} training scenes of {object_name}")


@torch.no_grad()
def predict_sdf(module, z: torch.Tensor, xyz: np.ndarray | torch.Tensor, chunk: int = 65536,
                bf16: bool | None = None) -> np.ndarray:
    """(Q, 2) predicted object / hand SDF (normalised units) of code ``z`` (d,) at points (Q, 3),
    computed on the module's device, returned on the host."""
    dev = next((p.device for p in module.parameters()), torch.device("cpu"))
    x = torch.as_tensor(np.asarray(xyz, np.float32)).to(dev)
    z = z.to(dev)
    out = []
    for s in range(0, len(x), chunk):
        with autocast_bf16(flag=bf16, device_type=dev.type):
            out.append(module(z[None], x[None, s:s + chunk]).float()[0])
    return torch.cat(out).cpu().numpy() if out else np.zeros((0, 2), np.float32)


def contact_agreement(module, z_test: torch.Tensor, zt: np.ndarray, zb: np.ndarray, ht: np.ndarray, hands: list[str],
                      test, train, obj, conf) -> dict:
    """Per hand, the mean precision and recall (:func:`ngmodel.metrics.contact_precision_recall`)
    of the object points the decoded hand surface touches (predicted hand SDF within
    ``conf.contact_m``) against the true contacts (stored contact map's distance within
    ``conf.contact_m``) of the nearest training grasp in latent L1 and of the test grasp itself,
    within ``conf.contact_radius_m``."""
    from ngmodel.metrics import contact_precision_recall

    pts_n = obj.points
    pts_m = obj.to_metres(pts_n)
    alpha_m = float(obj.attrs.get("alpha_m", 0.05))
    tb = train.contact.numpy()
    nearest = np.abs(zt[:, None, :] - zb[None, :, :]).sum(-1).argmin(1)

    def true_set(phi: np.ndarray) -> np.ndarray:  # phi = exp(-d / alpha): d <= contact_m
        return pts_m[-alpha_m * np.log(np.clip(phi, 1e-30, 1.0)) <= conf.contact_m]

    out = {}
    for h, name in enumerate(hands):
        rows = []
        for k in np.flatnonzero(ht == h):
            d_hand_m = predict_sdf(module, z_test[k], pts_n, bf16=conf.infer.bf16)[:, 1] * obj.scale_m
            pred = pts_m[d_hand_m <= conf.contact_m]
            rows.append((*contact_precision_recall(pred, true_set(tb[nearest[k]]), conf.contact_radius_m),
                         *contact_precision_recall(pred, true_set(test.contact[k].numpy()), conf.contact_radius_m)))
        a = np.array(rows, float).reshape(-1, 4)
        mean = [float(np.nanmean(c)) if np.isfinite(c).any() else float("nan") for c in a.T]
        out[name] = {"precision_nearest": mean[0], "recall_nearest": mean[1], "precision_own": mean[2],
                     "recall_own": mean[3], "scenes": len(rows)}
    return out


def inside_recalls(module, codes: torch.Tensor, xyz: torch.Tensor, sdf: torch.Tensor, samples: int = 4096,
                   seed: int = 0, bf16: bool | None = None) -> dict[str, float]:
    """Share of the scenes' inside samples predicted inside, per output (``object``, ``hand``).

    ``codes`` (S, d), ``xyz`` (S, N, 3) and ``sdf`` (S, N, 2) in normalised units; ``samples`` of
    each scene's N, drawn with ``seed``. A hand output that never turns negative scores 0 here
    while its L1 can still be small (most inside-hand samples are within a millimetre of the skin).
    """
    from ngmodel.losses import inside_recall

    g = torch.Generator().manual_seed(seed)
    preds, targets = [], []
    for k in range(len(codes)):
        pick = torch.randperm(xyz.shape[1], generator=g)[:samples]
        preds.append(torch.as_tensor(predict_sdf(module, codes[k], xyz[k, pick], bf16=bf16)))
        targets.append(sdf[k, pick].float())
    if not preds:
        return {"object": float("nan"), "hand": float("nan")}
    f, t = torch.cat(preds), torch.cat(targets)
    return {"object": float(inside_recall(f[:, 0], t[:, 0])), "hand": float(inside_recall(f[:, 1], t[:, 1]))}


def uniform_ball(n: int, seed: int) -> np.ndarray:
    from ngdata.sdf_samples import uniform_in_ball

    return uniform_in_ball(n, np.random.default_rng(seed)).astype(np.float32)


def zero_level_meshes(module, z: torch.Tensor, grid: int, bf16: bool | None = None):
    """Marching-cubes meshes (trimesh, normalised units) of the object and hand zero level sets."""
    import trimesh
    from skimage.measure import marching_cubes

    lin = np.linspace(-1, 1, grid, dtype=np.float32)
    pts = np.stack(np.meshgrid(lin, lin, lin, indexing="ij"), -1).reshape(-1, 3)
    f = predict_sdf(module, z, pts, bf16=bf16).reshape(grid, grid, grid, 2)
    meshes = []
    step = 2.0 / (grid - 1)
    for c in range(2):
        vol = f[..., c]
        if not np.isfinite(vol).all():
            raise NgModelError(f"the decoded {('object', 'hand')[c]} SDF has non-finite values on "
                               f"{int((~np.isfinite(vol)).sum())} of {vol.size} grid points: the model or its "
                               "code holds NaN or infinity, and the field has no zero level")
        if vol.min() >= 0 or vol.max() <= 0:
            meshes.append(None)
            continue
        try:
            v, fc, _, _ = marching_cubes(vol, level=0.0, spacing=(step, step, step))
        except (RuntimeError, ValueError) as exc:  # "No surface found at the given iso value"
            raise NgModelError(f"the decoded {('object', 'hand')[c]} SDF has no zero level on the {grid}^3 "
                               f"grid ({exc})") from None
        meshes.append(trimesh.Trimesh(v - 1.0, fc, process=False))
    return meshes


def scene_chamfers(module, z, gt_obj: np.ndarray, gt_hand: np.ndarray, queries: np.ndarray,
                   surf_obj: np.ndarray | None, surf_hand: np.ndarray | None, scale_m: float, conf: ChamferConf,
                   bf16: bool | None) -> dict:
    """Both protocols for one scene (paper: x1e-3 normalised; surface: millimetres)."""
    f = predict_sdf(module, z, queries, bf16=bf16)
    r = inside_chamfers(queries, f[:, 0], f[:, 1], gt_obj, gt_hand, conf.threshold)
    if surf_obj is not None:
        meshes = zero_level_meshes(module, z, conf.grid, bf16)
        for name, mesh, gt in (("object", meshes[0], surf_obj), ("hand", meshes[1], surf_hand)):
            if mesh is None:
                r[f"surface_l1_mm_{name}"] = float("inf")
                continue
            pts = np.asarray(mesh.sample(conf.surface_points))
            r[f"surface_l1_mm_{name}"] = 1e3 * scale_m * chamfer_l1(pts, gt)
    return r


def inside_chamfers(queries: np.ndarray, sdf_object: np.ndarray, sdf_hand: np.ndarray, gt_obj: np.ndarray,
                    gt_hand: np.ndarray, threshold: float = 1e-4) -> dict:
    """The paper protocol (x1e-3) for given SDF values (Q, each) at ``queries`` (Q, 3): the queries
    with SDF < ``threshold`` against the ground-truth clouds. It scores interior points against
    surface clouds, so the exact SDF pays for the object's depth (1 / scale^2) and for the query
    density; it is a reference, not a lower bound (a thin shell under the surface scores lower)."""
    return {"cd_object": 1e3 * chamfer_paper(queries[sdf_object < threshold], gt_obj),
            "cd_hand": 1e3 * chamfer_paper(queries[sdf_hand < threshold], gt_hand)}


def _cached(cache: dict, key: tuple, make):
    if key not in cache:
        cache[key] = make()
    return cache[key]


def _meshes(obj_data, hand_name: str, cache: dict):
    """The watertight object and the hand model of a scene, loaded once per evaluation."""
    from ngdata.hands import load_hand

    return (_cached(cache, ("obj", obj_data.name), obj_data.load_object),
            _cached(cache, ("hand", hand_name), lambda: load_hand(hand_name)))


def exact_hand_sdf(obj_data, hand, T_base: np.ndarray, q: np.ndarray, queries_m: np.ndarray) -> np.ndarray:
    """(Q,) exact signed distance (normalised units) of the posed watertight hand at ``queries_m``
    (metres, object frame); +inf outside the hand's bounding box, where nothing is inside it."""
    from ngdata.contact import HAND_SIGN
    from ngdata.sdf import SignedDistance

    hm = hand.mesh(T_base, q)
    sd = np.full(len(queries_m), np.inf)
    lo, hi = hm.bounds[0] - 1e-3, hm.bounds[1] + 1e-3
    near = np.flatnonzero(((queries_m >= lo) & (queries_m <= hi)).all(axis=1))
    if len(near):
        sd[near] = SignedDistance(hm.vertices, hm.faces, sign=HAND_SIGN)(queries_m[near]) / obj_data.scale_m
    return sd


def _ground_truth_surfaces(obj_data, hand_data, i: int, n: int, seed: int, cache: dict):
    """Object and posed-hand surface samples of scene i in normalised units (from the meshes)."""
    from ngdata.objects import sample_surface

    obj, hand = _meshes(obj_data, hand_data.name, cache)
    skey = ("obj_surface", obj_data.name, n, seed)
    if skey not in cache:  # the same for every scene of the object
        cache[skey] = obj_data.to_normalised(obj.sample_surface(n, seed=seed)[0])
    so = cache[skey]
    hm = hand.mesh(hand_data.array("T_base", i), hand_data.array("q", i))
    sh = obj_data.to_normalised(sample_surface(hm, n, seed=seed + 1)[0])
    return so, sh


def evaluate(conf: EvalConf) -> dict:
    """Run the whole evaluation; returns the results (also written as results.json)."""
    from ngdata.store import open_dataset
    from ngmodel.data import load_scenes

    t_start = time.time()
    conf.infer.check()  # infer.lr=0, infer.samples=0, ...: before the checkpoint is loaded
    device = resolve_device(conf.device)
    if device.type == "cpu":
        tune_allocator()  # the 1M-query forward passes allocate activation-sized buffers per chunk
    ckpt = resolve_checkpoint(conf.checkpoint)
    module = load_model(ckpt).to(device)
    hp = module.hparams
    dataset = conf.dataset or hp.get("dataset")
    if not dataset:
        raise NgModelError(f"{ckpt}: the checkpoint does not record its dataset; pass dataset=PATH")
    ds = open_dataset(dataset)
    object_name = hp.get("object")
    hands = list(hp.get("hands"))
    from ngdata.paths import check_out_dir

    out = check_out_dir(Path(conf.out) if conf.out else ckpt.parent.parent / "eval", "out")
    (out / "fig").mkdir(parents=True, exist_ok=True)
    if object_name not in ds.objects:
        check_model_matches(module, ds, object_name, [], ckpt)
    train = load_scenes(ds, object_name, "train", hands)
    check_model_matches(module, ds, object_name, train.labels(), ckpt)
    test = load_scenes(ds, object_name, conf.split, hands)
    obj = ds.object(object_name)
    scale = obj.scale_m
    if obj.normalisation.get("rule") != "object":
        log.warning("%s: %s was normalised with the store-dependent `scene` rule (a store built before data "
                    "version 16): its scale %.3f m depends on the store's grasps, so its Chamfer distances are not "
                    "on the paper's scale; rebuild the store for the object-only rule", dataset, object_name, scale)

    # 1. latent inference, batched over all test scenes
    t0 = time.time()
    if conf.codes:  # re-score codes inferred by an earlier evaluation (another Chamfer protocol, say)
        z_test, record, conf.infer = load_inferred_codes(conf.codes, test.labels())
    else:
        z_test, record = infer_latents(module, test.xyz, test.sdf, conf.infer)
        z_test = z_test.cpu()
    t_infer = time.time() - t0
    torch.save({"codes": z_test, "labels": test.labels(), "infer": asdict(conf.infer), "record": record},
               out / "codes_test.pt")
    z_train = module.codes.weight.detach().float().cpu()

    # 2. Chamfer, both protocols
    queries = uniform_ball(conf.chamfer.queries, conf.chamfer.seed)
    cache: dict = {}
    per_scene, oracle_scene, hand_outside = [], [], []
    t0 = time.time()
    if conf.chamfer.oracle:  # the exact object SDF is the same for every scene of the object
        queries_m = obj.to_metres(queries)
        exact_obj = _cached(cache, ("obj", obj.name), obj.load_object).signed_distance(queries_m) / scale
    for k in range(len(test)):
        hname, i = test.hands[int(test.hand[k])], int(test.index[k])
        hd = obj.hand(hname)
        pts, _, lab = hd.cloud(i)
        hand_outside.extend(np.linalg.norm(pts[lab > 0], axis=1) > 1.0)  # no query reaches these
        so, sh = _ground_truth_surfaces(obj, hd, i, conf.chamfer.surface_points, conf.chamfer.seed, cache)
        r = scene_chamfers(module, z_test[k], pts[lab == 0], pts[lab > 0], queries, so, sh, scale, conf.chamfer,
                           conf.infer.bf16)
        per_scene.append({"hand": hname, "index": i, **r})
        if conf.chamfer.oracle:
            exact_hand = exact_hand_sdf(obj, _meshes(obj, hname, cache)[1], hd.array("T_base", i), hd.array("q", i),
                                        queries_m)
            r = inside_chamfers(queries, exact_obj, exact_hand, pts[lab == 0], pts[lab > 0], conf.chamfer.threshold)
            oracle_scene.append({"hand": hname, "index": i, **r})
    t_chamfer = time.time() - t0
    outside_share = float(np.mean(hand_outside)) if hand_outside else float("nan")

    # 3. retrieval: test against training grasps, all and other hands only, per hand
    zt, zb = z_test.numpy(), z_train.numpy()
    pt, pb = test.contact.numpy(), train.contact.numpy()
    ht, hb = test.hand.numpy(), train.hand.numpy()
    ret_all = retrieval(zt, zb, pt, pb, conf.ks)
    ret_other = retrieval(zt, zb, pt, pb, conf.ks, mask=ht[:, None] != hb[None, :])
    ret_hand = {}
    for h, name in enumerate(hands):
        q = ht == h
        ret_hand[name] = retrieval(zt[q], zb, pt[q], pb, conf.ks)
    # the same on the training set (leave-one-out: a grasp never retrieves itself)
    ret_train = retrieval(zb, zb, pb, pb, conf.ks, mask=~np.eye(len(zb), dtype=bool))
    gap = latent_gap(zt, zb)

    # 3b. the contacts the pose task stands on: decoded from each inferred code against the true
    # contacts of the nearest training grasp (latent L1), and of the test grasp itself
    contacts = contact_agreement(module, z_test, zt, zb, ht, hands, test, train, obj, conf)

    # 4. Chamfer on a few training scenes with their trained codes (the paper's appendix table)
    train_scene = []
    for h, hname in enumerate(hands):
        picks = np.flatnonzero(hb == h)[: conf.chamfer.train_scenes_per_hand]
        for k in picks:
            i = int(train.index[k])
            pts, _, lab = obj.hand(hname).cloud(i)
            r = scene_chamfers(module, z_train[k], pts[lab == 0], pts[lab > 0], queries, None, None, scale,
                               conf.chamfer, conf.infer.bf16)
            train_scene.append({"hand": hname, "index": i, **r})

    def finite_mean(vals: list[float]) -> float:
        ok = [v for v in vals if np.isfinite(v)]
        return float(np.mean(ok)) if ok else float("nan")

    def table_row(scenes: list[dict], ret: dict) -> dict:
        """Means over scenes; a scene whose prediction has no inside point (Chamfer undefined) is
        left out of the mean and counted under ``empty``."""
        row = {"cd_object": finite_mean([s["cd_object"] for s in scenes])}
        empty = {"object": int(sum(not np.isfinite(s["cd_object"]) for s in scenes))}
        for name in hands:
            vals = [s["cd_hand"] for s in scenes if s["hand"] == name]
            row[f"cd_{name}"] = finite_mean(vals)
            empty[name] = int(sum(not np.isfinite(v) for v in vals))
        row["empty"] = empty
        row.update({k: ret[1][k] for k in ("near_z", "near_gt", "far_z", "far_gt")})
        return row

    from ngmodel.paper import paper_row

    results = {
        "object": object_name, "checkpoint": str(ckpt), "dataset": str(dataset), "split": conf.split,
        "test_scenes": len(test), "train_scenes": len(train), "hands": hands, "scale_m": scale, "device": str(device),
        "normalisation": obj.normalisation, "hand_cloud_outside_unit_sphere": outside_share,
        "test": table_row(per_scene, ret_all), "train": table_row(train_scene, ret_train),
        "oracle": ({k: v for k, v in table_row(oracle_scene, ret_all).items() if k.startswith("cd_") or k == "empty"}
                   if oracle_scene else None),
        "paper": paper_row(object_name),
        "surface_l1_mm": {
            "object": finite_mean([s["surface_l1_mm_object"] for s in per_scene]),
            **{name: finite_mean([s["surface_l1_mm_hand"] for s in per_scene if s["hand"] == name])
               for name in hands}},
        "retrieval": {"all": ret_all, "other_hands": ret_other, "per_hand": ret_hand, "train": ret_train},
        "latent_gap": gap, "contacts": contacts,
        "inside_recall": {"test": inside_recalls(module, z_test, test.xyz, test.sdf, bf16=conf.infer.bf16),
                          "train": inside_recalls(module, z_train, train.xyz, train.sdf, bf16=conf.infer.bf16)},
        "per_scene": per_scene, "inference": {**record["final"], "seconds": t_infer, "scenes": len(test),
                                              "iterations": conf.infer.iterations},
        "seconds": {"inference": t_infer, "chamfer": t_chamfer},
        "config": asdict(conf),
    }
    if conf.figures:
        from ngmodel.report_figures import make_figures

        results["figures"] = make_figures(out / "fig", module, ds, obj, train, test, z_train, z_test, results, conf,
                                          cache)
    results["seconds"]["total"] = time.time() - t_start
    from ngmodel.report import write_report

    results["report"] = str(out / "index.html")
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    write_report(out, results)
    return results
