"""Loss curves with torch's dropout vs ngmodel's FastDropout (the speed-up must not change training).

Trains the same config twice (same seed) with ``model.dropout_impl=torch`` and ``=fast`` and
records the per-epoch mean losses; prints both curves and their largest relative gap, and writes JSON.

    python bench/dropout_curves.py --dataset outputs/demo/dataset/dataset.zarr --epochs 30
"""

from __future__ import annotations

import argparse
import json
import tempfile


def curves(dataset: str, epochs: int, impl: str, threads: int) -> list[dict]:
    import lightning as L
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from ngdata.config import CONF_DIR
    from ngmodel.config import register_configs
    from ngmodel.train import run_train

    class Record(L.Callback):
        def __init__(self):
            self.rows = []

        def on_train_epoch_end(self, trainer, module):
            m = trainer.callback_metrics
            self.rows.append({k.split("/")[1].removesuffix("_epoch"): float(v) for k, v in m.items()
                              if k.startswith("loss/") and k.endswith("_epoch")})

    register_configs()
    with tempfile.TemporaryDirectory() as out:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = OmegaConf.to_object(compose("train", overrides=[
                f"dataset={dataset}", "experiment=demo", f"out={out}", f"trainer.max_epochs={epochs}",
                f"model.dropout_impl={impl}", f"trainer.threads={threads}", "trainer.checkpoint_every=1000"]))
        rec = Record()
        run_train(cfg, callbacks=[rec])
    return rec.rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="outputs/demo/dataset/dataset.zarr")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="bench/results/dropout_curves.json")
    args = ap.parse_args()
    res = {impl: curves(args.dataset, args.epochs, impl, args.threads) for impl in ("torch", "fast")}
    keys = ("sdf_object", "sdf_hand", "total")
    print(f"{'epoch':>5} " + " ".join(f"{impl + ' ' + k:>18}" for impl in res for k in keys))
    for e in range(args.epochs):
        print(f"{e:>5} " + " ".join(f"{res[impl][e][k]:>18.5f}" for impl in res for k in keys))
    tail = max(1, args.epochs // 5)  # compare the last fifth of the curves
    gap = {k: max(abs(a[k] - b[k]) / max(abs(a[k]), 1e-12) for a, b in zip(res["torch"][-tail:], res["fast"][-tail:], strict=True))
           for k in keys}
    print("largest relative gap over the last", tail, "epochs:", {k: round(v, 3) for k, v in gap.items()})
    with open(args.out, "w") as f:
        json.dump({"epochs": args.epochs, "dataset": args.dataset, "curves": res, "relative_gap_last": gap}, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
