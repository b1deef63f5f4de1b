"""Latent inference benchmark: all test grasps of one object at once (InferConf defaults, the
paper's: a random start, 800 iterations, 8,000 samples per grasp per iteration), bf16 autocast where the CPU computes bf16 natively and
fp32 elsewhere (``--precisions auto``, the default; ``fp32,bf16`` for both).
Each setting also reports what the codes are worth: retrieval of the test grasps against the trained
codes (Near Z / Near GT at K = 1, Spearman of latent vs contact-map distances) and the codes' mean
L2 norm beside the trained codes', and the share of the inside samples predicted inside per output
(0 iterations: the initial codes as they are). ``--lrs 0.005,0.05`` compares inference learning rates,
``--budgets 800x512,200x2048`` iterations x samples per iteration at the same cost, and
``--split unused`` runs on the held-out grasps no evaluation uses (for choosing settings without
looking at the test split).

    python bench/infer.py --checkpoint outputs/train/cpu/cracker_box --out bench/results/infer.json
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", required=True, help="train run folder or .ckpt")
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--iterations", type=int, default=800)
    ap.add_argument("--samples", type=int, default=None, help="per grasp per iteration (default: InferConf's)")
    ap.add_argument("--precisions", default="auto",
                    help="comma-separated: fp32, bf16, auto (bf16 only with AMX or AVX512-BF16: emulated bf16 is ~48x slower)")
    ap.add_argument("--lrs", default=None, help="comma-separated inference learning rates (default: InferConf's)")
    ap.add_argument("--inits", default=None, help="comma-separated: random, train (default: InferConf's)")
    ap.add_argument("--budgets", default=None, help="comma-separated ITERATIONSxSAMPLES, e.g. 800x512,200x2048 "
                    "(overrides --iterations and --samples)")
    ap.add_argument("--init-samples", default=None,
                    help="comma-separated samples per scene for scoring the training codes (init=train; default: InferConf's)")
    ap.add_argument("--decay-at", type=float, default=None, help="lr x0.1 every this fraction of the iterations (default: InferConf's)")
    ap.add_argument("--split", default="test", choices=["test", "unused"], help="grasps to infer")
    ap.add_argument("--out", default="bench/results/infer.json")
    args = ap.parse_args()
    from ngdata.store import open_dataset
    from ngmodel.data import load_scenes
    from ngmodel.evaluate import inside_recalls, load_model, resolve_checkpoint
    from ngmodel.infer import InferConf, infer_latents
    from ngmodel.metrics import retrieval

    ckpt = resolve_checkpoint(args.checkpoint)
    module = load_model(ckpt)
    ds = open_dataset(args.dataset or module.hparams["dataset"])
    hands = list(module.hparams["hands"])
    test = load_scenes(ds, module.hparams["object"], args.split, hands)
    train = load_scenes(ds, module.hparams["object"], "train", hands)
    z_train = module.codes.weight.detach().float()
    lrs = [float(v) for v in args.lrs.split(",")] if args.lrs else [InferConf().lr]
    inits = args.inits.split(",") if args.inits else [InferConf().init]
    if args.budgets:
        budgets = [tuple(int(v) for v in b.split("x")) for b in args.budgets.split(",")]
    else:
        budgets = [(args.iterations, args.samples or InferConf().samples)]
    rows = []
    from ngmodel.speed import bf16_on

    flags = {"fp32": False, "bf16": True, "auto": None}  # auto: InferConf's rule (bf16 only where native)
    names = args.precisions.split(",")
    if bad := sorted(set(names) - set(flags)):
        ap.error(f"--precisions: unknown {', '.join(bad)}; use fp32, bf16 or auto")
    init_samples = [int(v) for v in args.init_samples.split(",")] if args.init_samples else [InferConf().init_samples]
    for bf16, lr, init, n_init, (iterations, samples) in [(bf16_on(flags[p]), lr, i, n, b) for p in names
                                                          for lr in lrs for i in inits for n in init_samples
                                                          for b in budgets]:
        conf = InferConf(iterations=iterations, samples=samples, bf16=bf16, lr=lr, init=init, init_samples=n_init)
        if args.decay_at is not None:
            conf.decay_at = args.decay_at
        t = time.perf_counter()
        z, rec = infer_latents(module, test.xyz, test.sdf, conf)
        dt = time.perf_counter() - t
        ret = retrieval(z.numpy(), z_train.numpy(), test.contact.numpy(), train.contact.numpy(), [1])
        row = {"bf16": bf16, "lr": lr, "init": init, "init_samples": n_init, "split": args.split, "decay_at": conf.decay_at,
               "scenes": len(test), "iterations": iterations, "samples": conf.samples, "seconds": dt,
               "points_per_second": len(test) * conf.samples * iterations / dt, "final": rec["final"],
               "near_z": ret[1]["near_z"], "near_gt": ret[1]["near_gt"], "spearman": ret["spearman"],
               "code_norm": float(z.norm(dim=1).mean()), "train_code_norm": float(z_train.norm(dim=1).mean()),
               "inside_recall": inside_recalls(module, z, test.xyz, test.sdf, bf16=bf16)}
        rows.append(row)
        fin, ins, nan = rec["final"], row["inside_recall"], float("nan")  # 0 iterations: the initial codes, no loss
        print(f"{'bf16' if bf16 else 'fp32'} lr {lr:g} init {init} ({n_init} samples): {len(test)} {args.split} grasps, {iterations} iterations x "
              f"{conf.samples} samples in {dt:.1f} s (final clamped L1 object {fin.get('sdf_object', nan):.4f}, "
              f"hand {fin.get('sdf_hand', nan):.4f}); Near Z {row['near_z']:.3f} (Near GT {row['near_gt']:.3f}), "
              f"Spearman {row['spearman']:.3f}, code norm {row['code_norm']:.3f} (trained "
              f"{row['train_code_norm']:.3f}), inside recall object {ins['object']:.2f}, hand {ins['hand']:.2f}")
    with open(args.out, "w") as f:
        json.dump({"checkpoint": str(ckpt), "rows": rows}, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
