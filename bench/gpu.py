"""GPU benchmark and paper-schedule training run, as one script for a short lease of a GPU machine.

Two subcommands:

``export`` (here, where the store and its dependencies are) writes one object's training split as
one torch file: the scenes' SDF samples and contact maps, and the metadata that makes a checkpoint
trained from it evaluable by ``ngmodel eval`` against the same store::

    python bench/gpu.py export --store outputs/datasets/cb38/dataset.zarr --object cracker_box --out .gpu/cb38.pt

``run`` (on the GPU machine; it needs only torch, lightning and numpy, which a GPU image has):

1. the device, and its bf16 matrix-multiply rate measured on an 8192^3 product;
2. the training step of the ``paper`` decoder at the paper's batch (16 scenes x 20,000 samples:
   decoder forward and backward, triplet and prior terms, Adam on decoder and codes) for fp32,
   bf16 autocast and bf16 with ``torch.compile``: ms per step, points/s, peak GPU memory, and the
   achieved FLOP/s (3 x the forward FLOPs, 2 per multiply-add: forward, input and weight gradients)
   as a share of the spec-sheet bf16 peak and of the measured matmul rate;
3. the paper schedule projected from the fastest step: 2,000 epochs of 250 scenes (5 hands x 50
   grasps) in steps of 16, for one object and for the paper's seven;
4. a real training of the exported object with the paper's settings (``ngmodel.module`` defaults,
   Lightning, bf16-mixed), stopped after ``--train-seconds``, written as a weights-only checkpoint
   for ``ngmodel eval checkpoint=... dataset=<the store>`` on the CPU afterwards.

Figures go to stdout and to ``--json`` (git revision, data version, command, machine)::

    python bench/gpu.py run --table .gpu/cb38.pt --out-dir $OUT --json $OUT/gpu.json

On a CPU, ``run --device cpu`` with a small ``--layers/--width/--samples`` checks the script.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# Dense bf16 tensor-core peaks from the vendors' spec sheets (TFLOP/s, without sparsity).
SPEC_BF16_TFLOPS = {"H100 80GB HBM3": 989.4, "H100 SXM": 989.4, "H100 PCIe": 756.5, "H100 NVL": 835.0,
                    "H200": 989.4, "A100": 312.0, "L40S": 362.1, "L4": 121.0, "A10": 125.0}
PAPER_SCENES, PAPER_EPOCHS, PAPER_BATCH, PAPER_SAMPLES, PAPER_OBJECTS = 250, 2000, 16, 20000, 7


def log(msg: str) -> None:
    print(msg, flush=True)


def spec_peak(name: str) -> float | None:
    """The spec-sheet dense bf16 peak (FLOP/s) of a GPU named ``name``; None where unknown."""
    for key in sorted(SPEC_BF16_TFLOPS, key=len, reverse=True):
        if key in name:
            return SPEC_BF16_TFLOPS[key] * 1e12
    return None


def meta(git_revision: str | None) -> dict:
    rev = git_revision
    if rev is None:
        try:
            r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
            rev = r.stdout.strip() or "unknown (no git checkout here)"
        except OSError:
            rev = "unknown (no git here)"
    import torch

    machine = {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__}
    if torch.cuda.is_available():
        p = torch.cuda.get_device_properties(0)
        machine.update(gpu=p.name, gpu_memory_gib=p.total_memory / 2**30, multiprocessors=p.multi_processor_count)
    return {"git_revision": rev, "command": " ".join(["python", *sys.argv]),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "machine": machine}


# ---------------------------------------------------------------------------------------------- export


def load_table(path):
    """An exported training split (``export``): tensors, plain data and the numpy arrays of ``offset_m``
    only (``weights_only``: a pickled callable in a file handed over is refused, not run)."""
    import numpy as np
    import torch

    core = getattr(np, "_core", None) or np.core
    allowed = [core.multiarray._reconstruct, core.multiarray.scalar, np.ndarray, np.dtype,
               *{type(np.dtype(t)) for t in (np.float64, np.float32, np.int64, np.int32, np.bool_)}]
    with torch.serialization.safe_globals(allowed):
        return torch.load(path, map_location="cpu", weights_only=True)


def export(store: str, object_name: str, out: str) -> None:
    import torch

    from ngdata.store import open_dataset
    from ngmodel.data import load_scenes

    ds = open_dataset(store)
    table = load_scenes(ds, object_name, "train")
    doc = {"xyz": table.xyz, "sdf": table.sdf, "contact": table.contact, "hand": table.hand, "index": table.index,
           "hands": table.hands, "object": object_name, "scale_m": table.scale_m, "offset_m": table.offset_m,
           "labels": table.labels(), "dataset": str(store), "dataset_build_key": ds.attrs.get("build_key"),
           "data_version": ds.attrs.get("data_version")}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    torch.save(doc, out)
    log(f"{out}: {len(table)} {object_name} training scenes of {len(table.hands)} hands, "
        f"{table.xyz.shape[1]} samples each ({Path(out).stat().st_size / 2**20:.1f} MiB)")


# ---------------------------------------------------------------------------------------------- run


def matmul_rate(device, n: int = 8192, reps: int = 10) -> float:
    import torch

    a = torch.randn(n, n, device=device, dtype=torch.bfloat16)
    b = torch.randn(n, n, device=device, dtype=torch.bfloat16)
    for _ in range(3):
        a @ b
    sync(device)
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    sync(device)
    return 2 * n**3 * reps / (time.perf_counter() - t)


def sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def module_conf(layers: int, width: int, dropout_impl: str = "torch") -> dict:
    """The paper's settings (the ngmodel.module and ngmodel.model defaults), decoder size as given."""
    from dataclasses import asdict

    from ngmodel.model import decoder_conf
    from ngmodel.module import LatentConf, LossConf, OptimConf

    model = decoder_conf("paper", layers=layers, width=width, dropout_layers=layers, dropout_impl=dropout_impl)
    return {"model": asdict(model),
            "latent": asdict(LatentConf()), "loss": asdict(LossConf()), "optim": asdict(OptimConf())}


def step_rate(variant: str, device, conf: dict, scenes: int, samples: int, steps: int, num_codes: int) -> dict:
    """Time ``steps`` training steps of ``NeuralGrasps`` (loss_terms, backward, Adam) on random data."""
    import torch

    from ngmodel.module import NeuralGrasps

    torch.manual_seed(0)
    module = NeuralGrasps(conf, num_codes, seed=0).to(device).train()
    if "compile" in variant:
        module.decoder.compile()
    opt = module.configure_optimizers()["optimizer"]
    bf16 = "bf16" in variant
    g = torch.Generator(device=device).manual_seed(0)
    batch = {"scene": torch.randperm(num_codes, device=device, generator=g)[:scenes],
             "xyz": torch.rand(scenes, samples, 3, device=device, generator=g) * 2 - 1,
             "sdf": torch.rand(scenes, samples, 2, device=device, generator=g) * 0.2 - 0.1,
             "contact": torch.rand(scenes, 2048, device=device, generator=g)}

    def step():
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = module.loss_terms(batch)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    t = time.perf_counter()
    warm = 10 if "compile" in variant else 3
    for _ in range(warm):
        step()
    sync(device)
    warmup_s = time.perf_counter() - t
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    t = time.perf_counter()
    for _ in range(steps):
        step()
    sync(device)
    dt = time.perf_counter() - t
    points = scenes * samples
    flops = 3 * module.decoder.flops_per_point() * points * steps / dt
    mem = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None
    return {"variant": variant, "scenes": scenes, "samples": samples, "steps": steps, "ms_per_step": 1e3 * dt / steps,
            "points_per_second": points * steps / dt, "flops_per_second": flops, "peak_memory_gib": mem,
            "warmup_seconds": warmup_s}


def train_exported(doc: dict, device, conf: dict, seconds: float, out_dir: Path, compile_: bool, samples: int,
                   scenes_per_batch: int, epochs: int) -> dict:
    import lightning as L
    import torch

    from ngmodel.data import DataConf, GraspDataModule, SceneTable
    from ngmodel.module import NeuralGrasps

    table = SceneTable(doc["xyz"], doc["sdf"], doc["contact"], doc["hand"], doc["index"], doc["hands"], doc["object"],
                       doc["scale_m"], doc["offset_m"])
    dm = GraspDataModule(doc["dataset"], doc["object"], DataConf(samples=samples, scenes_per_batch=scenes_per_batch))
    dm.table = table  # setup() keeps a table it has
    L.seed_everything(0, verbose=False)
    module = NeuralGrasps(conf, len(table), labels=doc["labels"], seed=0, object=doc["object"], hands=doc["hands"],
                          dataset=doc["dataset"], dataset_build_key=doc["dataset_build_key"])
    if compile_:
        module.decoder.compile()
    class EpochClock(L.Callback):
        """Wall-clock time at the end of every epoch: the rate after the first (compilation, warm-up)."""

        times: list[float] = []

        def on_train_epoch_end(self, trainer, pl_module) -> None:
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            self.times.append(time.perf_counter())

    clock = EpochClock()
    accel = "gpu" if device.type == "cuda" else "cpu"
    precision = "bf16-mixed" if device.type == "cuda" else "32-true"
    from lightning.pytorch.callbacks import Timer

    trainer = L.Trainer(accelerator=accel, devices=1, precision=precision, max_epochs=epochs,
                        callbacks=[clock, Timer(duration={"seconds": seconds}, interval="epoch")], logger=False,
                        enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                        reload_dataloaders_every_n_epochs=1, use_distributed_sampler=False)
    t = time.perf_counter()
    trainer.fit(module, datamodule=dm)
    dt = time.perf_counter() - t
    ckpt = out_dir / f"paper_{doc['object']}.ckpt"
    trainer.save_checkpoint(ckpt, weights_only=True)  # no optimiser state: small enough to bring back
    done = trainer.current_epoch
    per_epoch = len(table) * min(samples, table.xyz.shape[1])
    ts = clock.times
    steady = (per_epoch * (len(ts) - 1) / (ts[-1] - ts[0])) if len(ts) > 1 else per_epoch * done / max(dt, 1e-9)
    # (the Timer stops at an epoch end, so every interval is a whole epoch)
    return {"object": doc["object"], "scenes": len(table), "epochs_done": done, "epochs_planned": epochs,
            "steps": trainer.global_step, "seconds": dt, "points_per_second": steady,  # after the first epoch
            "final_losses": module.last_epoch_terms, "checkpoint": ckpt.name,
            "epochs_per_hour": 3600 * done / max(dt, 1e-9)}


def run(args, save=lambda result: None) -> dict:
    """The benchmark; ``save(result)`` is called after each phase (nothing is lost if a later one fails)."""
    import torch

    device = torch.device(args.device)
    result = {**meta(args.git_revision), "device": str(device)}
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
    peak = spec_peak(name) if device.type == "cuda" else None
    result["gpu"] = {"name": name, "spec_bf16_flops": peak}
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = False  # fp32 is fp32; bf16 is asked for by name
        rate = matmul_rate(device)
        result["gpu"]["matmul_bf16_flops_measured"] = rate
        log(f"{name}: bf16 matmul 8192^3 {rate / 1e12:.0f} TFLOP/s (spec {peak / 1e12 if peak else float('nan'):.0f})")
    conf = module_conf(args.layers, args.width, args.dropout)
    variants = ["fp32", "bf16", "bf16+compile"] if not args.no_compile else ["fp32", "bf16"]
    if device.type != "cuda":
        variants = [v for v in variants if "bf16" not in v] + (["fp32+compile"] if not args.no_compile else [])
    rows = []
    for v in variants:
        try:
            r = step_rate(v, device, conf, args.scenes, args.samples, args.steps, PAPER_SCENES)
        except Exception as exc:  # a variant that fails (a compiler missing, memory) is recorded, not fatal
            r = {"variant": v, "error": f"{type(exc).__name__}: {exc}"[:500]}
            log(f"  {v}: failed: {r['error']}")
            rows.append(r)
            continue
        if peak:
            r["share_of_spec_bf16_peak"] = r["flops_per_second"] / peak
        if "matmul_bf16_flops_measured" in result["gpu"]:
            r["share_of_measured_matmul"] = r["flops_per_second"] / result["gpu"]["matmul_bf16_flops_measured"]
        rows.append(r)
        mem = f", {r['peak_memory_gib']:.1f} GiB" if r["peak_memory_gib"] is not None else ""
        share = f", {100 * r['share_of_spec_bf16_peak']:.0f}% of the bf16 peak" if peak else ""
        log(f"  {v:>13}: {r['ms_per_step']:.1f} ms/step, {r['points_per_second'] / 1e6:.2f} M points/s, "
            f"{r['flops_per_second'] / 1e12:.1f} TFLOP/s{share}{mem} (warm-up {r['warmup_seconds']:.0f} s)")
    result["steps"] = rows
    save(result)
    ok = [r for r in rows if "error" not in r]
    if ok:
        best = min(ok, key=lambda r: r["ms_per_step"])
        steps = PAPER_EPOCHS * math.ceil(PAPER_SCENES / PAPER_BATCH)
        scale = (PAPER_BATCH * PAPER_SAMPLES) / (args.scenes * args.samples)  # where a smaller batch was timed
        one = steps * best["ms_per_step"] * scale / 1e3
        result["projection"] = {"variant": best["variant"], "steps": steps, "seconds_one_object": one,
                                "seconds_seven_objects": PAPER_OBJECTS * one,
                                "basis": "training steps alone (the fastest variant), no data loading or logging"}
        log(f"paper schedule ({steps} steps of 16 x 20,000 points, {best['variant']}): one object "
            f"{one / 60:.1f} min, seven {PAPER_OBJECTS * one / 3600:.2f} h")
    if args.table and args.train_seconds > 0:
        doc = load_table(args.table)
        use_compile = bool(ok) and "compile" in min(ok, key=lambda r: r["ms_per_step"])["variant"]
        out_dir = Path(args.out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        log(f"training {doc['object']} ({len(doc['labels'])} scenes) with the paper's settings for up to "
            f"{args.train_seconds:.0f} s{' (compiled)' if use_compile else ''}")
        save(result)
        try:
            tr = train_exported(doc, device, conf, args.train_seconds, out_dir, use_compile, args.samples,
                                args.scenes, args.epochs)
        except Exception as exc:  # keep the step figures
            result["training"] = {"error": f"{type(exc).__name__}: {exc}"[:1000]}
            log(f"training failed: {result['training']['error']}")
            return result
        tr["data_version"] = doc.get("data_version")
        per_epoch_paper = PAPER_SCENES * PAPER_SAMPLES
        tr["projected_seconds_paper_schedule"] = (PAPER_EPOCHS * per_epoch_paper / tr["points_per_second"]
                                                  if tr["points_per_second"] > 0 else float("nan"))
        result["training"] = tr
        result["data_version"] = doc.get("data_version")
        log(f"  {tr['epochs_done']} of {tr['epochs_planned']} epochs ({tr['steps']} steps) in {tr['seconds']:.0f} s, "
            f"{tr['points_per_second'] / 1e6:.2f} M points/s with Lightning; the paper schedule at this rate: "
            f"{tr['projected_seconds_paper_schedule'] / 60:.1f} min per object; checkpoint {tr['checkpoint']}")
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    ex = sub.add_parser("export", help="one object's training split as a torch file")
    ex.add_argument("--store", required=True)
    ex.add_argument("--object", required=True)
    ex.add_argument("--out", required=True)
    r = sub.add_parser("run", help="the benchmark and the training run")
    r.add_argument("--device", default="cuda")
    r.add_argument("--table", default=None, help="an exported training split (export); none: no training run")
    r.add_argument("--out-dir", default="outputs/bench_gpu")
    r.add_argument("--json", default=None, help="default: <out-dir>/gpu.json")
    r.add_argument("--steps", type=int, default=100, help="timed steps per variant")
    r.add_argument("--scenes", type=int, default=PAPER_BATCH)
    r.add_argument("--samples", type=int, default=PAPER_SAMPLES)
    r.add_argument("--layers", type=int, default=12)
    r.add_argument("--width", type=int, default=512)
    r.add_argument("--dropout", choices=["torch", "fast"], default="torch",
                   help="model.dropout_impl (fast is torch's dropout off the CPU)")
    r.add_argument("--epochs", type=int, default=PAPER_EPOCHS)
    r.add_argument("--train-seconds", type=float, default=300.0)
    r.add_argument("--no-compile", action="store_true")
    r.add_argument("--git-revision", default=None, help="recorded where the machine has no git checkout")
    args = ap.parse_args()
    if args.cmd == "export":
        export(args.store, args.object, args.out)
        return
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"bench/gpu.py: error: --device {args.device}: no CUDA GPU here (use --device cpu to check the script)",
              file=sys.stderr)
        sys.exit(2)
    path = Path(args.json or Path(args.out_dir) / "gpu.json")
    path.parent.mkdir(parents=True, exist_ok=True)

    def save(result: dict) -> None:
        path.write_text(json.dumps(result, indent=2, default=float))

    save(run(args, save))
    log(f"wrote {path}")


if __name__ == "__main__":
    main()
