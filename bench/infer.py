"""Latent inference benchmark: all test grasps of one object at once (InferConf defaults: 800
iterations, 512 samples per grasp per iteration), bf16 autocast (``--precisions fp32,bf16`` for both).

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
    ap.add_argument("--precisions", default="bf16")
    ap.add_argument("--out", default="bench/results/infer.json")
    args = ap.parse_args()
    from ngdata.store import open_dataset
    from ngmodel.data import load_scenes
    from ngmodel.evaluate import load_model, resolve_checkpoint
    from ngmodel.infer import InferConf, infer_latents

    ckpt = resolve_checkpoint(args.checkpoint)
    module = load_model(ckpt)
    ds = open_dataset(args.dataset or module.hparams["dataset"])
    test = load_scenes(ds, module.hparams["object"], "test", list(module.hparams["hands"]))
    rows = []
    for bf16 in [p == "bf16" for p in args.precisions.split(",")]:
        conf = InferConf(iterations=args.iterations, bf16=bf16)
        if args.samples:
            conf.samples = args.samples
        t = time.perf_counter()
        _, rec = infer_latents(module, test.xyz, test.sdf, conf)
        dt = time.perf_counter() - t
        rows.append({"bf16": bf16, "scenes": len(test), "iterations": args.iterations, "samples": conf.samples,
                     "seconds": dt, "points_per_second": len(test) * conf.samples * args.iterations / dt,
                     "final": rec["final"]})
        print(f"{'bf16' if bf16 else 'fp32'}: {len(test)} test grasps, {args.iterations} iterations x {conf.samples} "
              f"samples in {dt:.1f} s "
              f"(final clamped L1 object {rec['final']['sdf_object']:.4f}, hand {rec['final']['sdf_hand']:.4f})")
    with open(args.out, "w") as f:
        json.dump({"checkpoint": str(ckpt), "rows": rows}, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
