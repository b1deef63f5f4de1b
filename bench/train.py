"""Training-speed benchmark of the ``paper`` decoder (12 x 512, BatchNorm, dropout) on this CPU.

Measures, in one run: this machine's bf16 and fp32 matrix-multiply peak (a 4096^3 matmul), then
training points per second (forward + backward + Adam on codes and decoder) for several variants,
their achieved FLOP/s (3 x the forward multiply-adds: forward, input and weight gradients) as a
fraction of the bf16 peak, and each variant's peak memory (a child process per variant, ru_maxrss).
Variants: torch's dropout vs ``ngmodel.speed.FastDropout``, glibc's default allocator vs
``ngmodel.speed.tune_allocator``. A profile of the best variant (top operators by self CPU time) goes into the JSON.

    python bench/train.py            # the bf16 set where the CPU computes bf16 natively, else fp32-sizes
    python bench/train.py --set fp32-sizes --out bench/results/train_fp32_sizes.json

``--set fp32-sizes`` is for CPUs without AMX or AVX512-BF16, where bf16 is emulated: fp32 points per
second of the paper decoder against narrower and shallower ones, measured against the fp32 peak.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import time

VARIANTS = {
    # name: (precision, compile, dropout impl, tuned allocator, points per step, layers, width)
    "fp32 naive (16 x 2048 points/step)": ("fp32", False, "torch", False, 32768, 12, 512),
    "bf16 autocast (16 x 2048)": ("bf16", False, "torch", False, 32768, 12, 512),
    "bf16 autocast, compiled (16 x 2048)": ("bf16", True, "torch", False, 32768, 12, 512),
    "bf16, fast dropout (16 x 2048)": ("bf16", False, "fast", False, 32768, 12, 512),
    "bf16, fast dropout, allocator (16 x 2048)": ("bf16", False, "fast", True, 32768, 12, 512),
    "bf16, fast dropout, allocator (16 x 4096)": ("bf16", False, "fast", True, 65536, 12, 512),
}

# For CPUs without native bf16 (AVX2 only), where bf16 is emulated and 48x slower than fp32: the paper
# decoder against narrower and shallower ones, all fp32 with the fast dropout and the tuned allocator.
FP32_SIZES = {
    "fp32, paper decoder 12 x 512 (16 x 2048)": ("fp32", False, "fast", True, 32768, 12, 512),
    "fp32, 12 x 512 (16 x 1024)": ("fp32", False, "fast", True, 16384, 12, 512),
    "fp32, 12 x 384 (16 x 2048)": ("fp32", False, "fast", True, 32768, 12, 384),
    "fp32, 12 x 256 (16 x 2048)": ("fp32", False, "fast", True, 32768, 12, 256),
    "fp32, 8 x 256 (16 x 2048)": ("fp32", False, "fast", True, 32768, 8, 256),
}
SETS = {"bf16": VARIANTS, "fp32-sizes": FP32_SIZES}


def matmul_peak(dtype_name: str, n: int = 4096, reps: int = 6) -> float:
    import torch

    dtype = {"bf16": torch.bfloat16, "fp32": torch.float32}[dtype_name]
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t)


def _variant(name: str, steps: int, q, precision: str, compile_: bool, dropout: str, alloc: bool, points: int,
             layers: int, width: int) -> None:
    import torch

    from ngmodel.model import Decoder, decoder_conf
    from ngmodel.speed import tune_allocator

    if alloc:
        tune_allocator()
    torch.manual_seed(0)
    scenes = 16
    per = points // scenes
    dec = Decoder(decoder_conf("paper", dropout_impl=dropout, layers=layers, width=width))
    codes = torch.nn.Embedding(250, 128)
    opt = torch.optim.Adam([{"params": dec.parameters(), "lr": 5e-4}, {"params": codes.parameters(), "lr": 1e-3}])
    fwd = torch.compile(dec) if compile_ else dec
    xyz = torch.rand(scenes, per, 3) * 2 - 1
    target = torch.rand(scenes, per, 2) * 0.1 - 0.05
    idx = torch.arange(scenes)

    def step():
        z = codes(idx)
        x = torch.cat([z[:, None].expand(scenes, per, 128), xyz], -1)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            pred = fwd(x)
        loss = (pred.float().clamp(-0.05, 0.05) - target).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(3):
        step()
    t = time.perf_counter()
    for _ in range(steps):
        step()
    dt = time.perf_counter() - t
    pps = points * steps / dt
    flops = 3 * dec.flops_per_point() * pps
    profile = None
    if q is not None and name.endswith("(16 x 4096)"):
        from torch.profiler import ProfilerActivity
        from torch.profiler import profile as prof

        with prof(activities=[ProfilerActivity.CPU]) as p:
            for _ in range(2):
                step()
        rows = sorted(p.key_averages(), key=lambda e: -e.self_cpu_time_total)[:12]
        total = sum(e.self_cpu_time_total for e in p.key_averages())
        profile = [{"op": e.key, "self_share": e.self_cpu_time_total / total} for e in rows]
    q.put({"variant": name, "layers": layers, "width": width, "flops_per_point_forward": dec.flops_per_point(),
           "points_per_step": points, "steps": steps, "seconds": dt, "points_per_second": pps,
           "flops_per_second": flops, "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "profile": profile})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None,
                    help="default: bench/results/train.json (bf16 set), bench/results/train_fp32_sizes.json (fp32-sizes)")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--set", choices=["auto", *sorted(SETS)], default="auto",
                    help="bf16: precision, dropout and allocator variants of the paper decoder (CPUs with AMX); "
                         "fp32-sizes: fp32 decoder sizes (CPUs without native bf16, where bf16 is emulated); "
                         "auto (default): bf16 where the CPU computes it natively, else fp32-sizes")
    args = ap.parse_args()
    import torch

    from ngmodel.speed import native_bf16

    if args.set == "auto":
        args.set = "bf16" if native_bf16() else "fp32-sizes"
    if args.out is None:
        args.out = {"bf16": "bench/results/train.json", "fp32-sizes": "bench/results/train_fp32_sizes.json"}[args.set]

    threads = torch.get_num_threads()
    # Without native bf16 a bf16 4096^3 matmul takes minutes; the fp32 set is measured against the fp32 peak.
    peak_fp32 = matmul_peak("fp32")
    peak_bf16 = matmul_peak("bf16") if args.set == "bf16" else None
    peak_ref, ref_name = (peak_bf16, "bf16") if peak_bf16 else (peak_fp32, "fp32")
    print(f"matmul peak ({threads} threads): fp32 {peak_fp32 / 1e9:.0f} GFLOP/s"
          + (f", bf16 {peak_bf16 / 1e9:.0f} GFLOP/s" if peak_bf16 else ""))
    ctx = mp.get_context("spawn")
    rows = []
    for name, spec in SETS[args.set].items():
        q = ctx.Queue()
        p = ctx.Process(target=_variant, args=(name, args.steps, q, *spec))
        p.start()
        r = q.get()
        p.join()
        r[f"fraction_of_{ref_name}_peak"] = r["flops_per_second"] / peak_ref
        rows.append(r)
        print(f"{name:<44} {r['points_per_second']:>9.0f} points/s  {r['flops_per_second'] / 1e9:>6.0f} GFLOP/s  "
              f"{100 * r[f'fraction_of_{ref_name}_peak']:>5.1f} % of {ref_name} peak  peak RSS {r['peak_rss_mib']:.0f} MiB")
    best = max(rows, key=lambda r: r["points_per_second"])
    if best.get("profile"):
        print("profile of", best["variant"], ":", ", ".join(f"{p['op']} {100 * p['self_share']:.0f}%"
                                                           for p in best["profile"][:6]))
    out = {"set": args.set, "threads": threads, "matmul_peak_bf16_flops": peak_bf16, "matmul_peak_fp32_flops": peak_fp32,
           "decoder": "paper preset (BatchNorm, dropout 0.2), latent 128; layers x width per variant",
           "variants": rows}
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
