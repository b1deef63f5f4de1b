"""The ``ngmodel`` command line: Hydra apps over the library (train, eval, transfer, pose) and ``table``.
Every command runs inside the error boundary of :mod:`ngdata.cli_errors` (docs/errors.md)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from ngdata.errors import NgDataError


def _precheck(argv: list[str], outs: tuple[str, ...] = ("out",), inputs: tuple[str, ...] = ()) -> None:
    """Literal path overrides checked before Hydra makes folders from them: outputs that cannot be written,
    inputs that do not exist (one line naming the setting)."""
    from ngdata.cli_errors import override_value
    from ngdata.paths import check_input_exists, check_out_dir

    for key in outs:
        if value := override_value(argv, key):
            check_out_dir(value, key)
    for key in inputs:
        if value := override_value(argv, key):
            if key == "checkpoint":
                from ngmodel.evaluate import resolve_checkpoint

                resolve_checkpoint(value)  # a missing path, a folder without a checkpoint, an empty file
            else:
                check_input_exists(value, key)


def _train_app(argv: list[str]) -> int:
    import hydra
    from omegaconf import DictConfig, OmegaConf

    from ngdata.cli_errors import HydraStatus, guard_job, run_hydra
    from ngdata.config import CONF_DIR, rewrite_object_override
    from ngdata.paths import check_input_exists, check_out_dir
    from ngmodel.config import register_configs
    from ngmodel.train import check_fresh_out, check_train_conf, format_metrics, run_train

    register_configs()

    overrides = rewrite_object_override(argv)
    from ngdata.cli_errors import override_value

    if (out := override_value(overrides, "out")) is not None:  # before Hydra writes .hydra/ into it
        check_fresh_out(out, override_value(overrides, "resume"))
    _precheck(overrides, inputs=("dataset",))
    argv0 = sys.argv[0]
    status = HydraStatus()

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="train")
    @guard_job("ngmodel train", status)
    def main(cfg: DictConfig) -> None:
        # Lightning's DDP launcher starts the other processes by running sys.argv again (with
        # `python -m` where this is a module run): make that this same `ngmodel train` command
        sys.argv = [argv0, "train", *overrides]
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        if HydraConfig.get().mode == RunMode.MULTIRUN and str(cfg.trainer.strategy).startswith("ddp"):
            # each DDP process re-runs the command: under -m every one would start the whole sweep
            raise NgDataError("-m (a sweep) with trainer.strategy=ddp: run one ngmodel train per object")
        conf = check_train_conf(OmegaConf.to_object(cfg))  # the settings before the paths: no folder made
        check_fresh_out(cfg.out, cfg.resume)
        check_out_dir(cfg.out)
        check_input_exists(cfg.dataset, "dataset")
        metrics = run_train(conf)
        if metrics.get("global_rank", 0) == 0:
            print(format_metrics(metrics))

    return run_hydra(main, "ngmodel train", overrides, status)


def _eval_app(argv: list[str]) -> int:
    import hydra
    from omegaconf import DictConfig, OmegaConf

    from ngdata.cli_errors import HydraStatus, guard_job, run_hydra
    from ngdata.config import CONF_DIR
    from ngdata.paths import check_input_exists, check_out_dir
    from ngmodel.config import register_configs
    from ngmodel.evaluate import evaluate

    register_configs()
    _precheck(argv, inputs=("checkpoint", "dataset"))
    status = HydraStatus()

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="eval")
    @guard_job("ngmodel eval", status)
    def main(cfg: DictConfig) -> None:
        if cfg.out:
            check_out_dir(cfg.out)
        if cfg.dataset:
            check_input_exists(cfg.dataset, "dataset")
        r = evaluate(OmegaConf.to_object(cfg))
        t = r["test"]
        print(f"{r['object']}: CD object {t['cd_object']:.2f} (x1e-3), Near Z {t['near_z']:.2f}, "
              f"Near GT {t['near_gt']:.2f}, Far Z {t['far_z']:.2f}, Far GT {t['far_gt']:.2f}")
        print(f"  report: {Path(r['report'])}")

    return run_hydra(main, "ngmodel eval", argv, status)


def _downstream_app(name: str):
    def app(argv: list[str]) -> int:
        import hydra
        from omegaconf import DictConfig, OmegaConf

        from ngdata.cli_errors import HydraStatus, guard_job, run_hydra
        from ngdata.config import CONF_DIR
        from ngdata.paths import check_input_exists, check_out_dir
        from ngmodel.config import register_configs
        from ngmodel.downstream import run_pose, run_transfer

        register_configs()
        _precheck(argv, inputs=("checkpoint", "dataset"))
        status = HydraStatus()

        @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name=name)
        @guard_job(f"ngmodel {name}", status)
        def main(cfg: DictConfig) -> None:
            if cfg.out:
                check_out_dir(cfg.out)
            if cfg.dataset:
                check_input_exists(cfg.dataset, "dataset")
            run(OmegaConf.to_object(cfg))

        def run(conf) -> None:
            if name == "pose":
                r = run_pose(conf)
                if "summary" not in r:  # one cloud
                    import numpy as np

                    T = np.asarray(r.get("T_contact", r["T_baseline"]))
                    print(f"{r['query']}: {r['object']} at (m) {np.round(T[:3, 3], 4).tolist()}, "
                          f"{'with contact' if 'T_contact' in r else 'baseline (no reachable grasp)'}")
                    if r["grasp"] is not None:
                        print(f"  execute {r['grasp_hand']} grasp {r['grasp']}: T_world_base and q in "
                              f"{r['file']}")
                    return
                s = r["summary"]
                print(f"pick success over {s['trials']} trials: baseline {s['success_baseline']:.3f}, with contact "
                      f"{s['success_contact']:.3f}, true pose {s['success_true_pose']:.3f}")
                if "baseline" in s:
                    print(f"  ADD-S median (mm): baseline {s['baseline']['adds_mm_median']:.1f}, with contact "
                          f"{s.get('contact', {}).get('adds_mm_median', float('nan')):.1f}")
                return
            r = run_transfer(conf)
            if "ranked" in r:
                print(f"{r['query']} -> {r['target']}:")
                for g in r["ranked"]:
                    print(f"  #{g['rank']} {r['target']} grasp {g['index']}  latent L1 {g['latent_l1']:.3f}  "
                          f"sim_success {g['sim_success']}")
                return
            h = r.get("headline") or {}
            print(f"transfer over {r['test_grasps']} test grasps; human -> fetch similarity "
                  f"{h.get('similarity', float('nan')):.3f} (oracle {h.get('oracle_similarity', float('nan')):.3f}), "
                  f"execution {h.get('execution_success', float('nan')):.2f}")

        return run_hydra(main, f"ngmodel {name}", argv, status)

    return app


def _number(cell: str):
    """A table.csv cell as JSON: a number where it is one, null where empty, else the text."""
    if cell == "" or cell == "None":
        return None
    try:
        return float(cell)
    except ValueError:
        return cell


def _table_app(argv: list[str]) -> int:
    """``ngmodel table PATH... [out=DIR] [--json]``: one Table 1 joined from several evaluations;
    ``--json`` prints the rows (and the downstream rows, where there are any) as one JSON document."""
    from ngmodel.report import join_tables

    as_json = "--json" in argv
    argv = [a for a in argv if a != "--json"]
    outs = [a.split("=", 1)[1] for a in argv if a.startswith("out=")]
    paths = [a for a in argv if not a.startswith("out=")]
    if not paths:
        print("usage: ngmodel table EVAL_OR_EXPERIMENT_FOLDER... [out=DIR] [--json]", file=sys.stderr)
        return 2
    from ngdata.paths import check_out_dir

    check_out_dir(outs[-1] if outs else "outputs/table")
    if as_json:
        import csv
        import json

        from ngdata.jsonout import json_stdout

        with json_stdout() as emit:
            md = join_tables(paths, outs[-1] if outs else "outputs/table")
            with open(md.parent / "table.csv", newline="") as f:
                rows = [{k: _number(v) for k, v in r.items()} for r in csv.DictReader(f)]
            doc = {"table1": rows, "files": {"md": str(md), "csv": str(md.parent / "table.csv")}}
            downstream = md.parent / "downstream.json"
            if downstream.exists():
                doc["downstream"] = json.loads(downstream.read_text())
            emit(doc)
        return 0
    md = join_tables(paths, outs[-1] if outs else "outputs/table")
    print(md.read_text(), end="")
    print(f"  tables: {md.parent / 'table.md'}, table.csv, table.tex")
    return 0


COMMANDS = {"train": _train_app, "eval": _eval_app, "transfer": _downstream_app("transfer"),
            "pose": _downstream_app("pose"), "table": _table_app}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    logging.getLogger("trimesh").setLevel(logging.ERROR)  # Hydra apps configure logging themselves
    from ngdata.cli import quiet_asyncio

    quiet_asyncio()  # a damaged store chunk: no "Task was destroyed but it is pending!" lines after the error
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: ngmodel COMMAND [key=value ...]   (Hydra overrides; --help after COMMAND for its config)")
        print("commands: " + ", ".join(COMMANDS))
        print("  train  dataset=PATH object=NAME [experiment=smoke|demo|cpu|cpu_fp32|paper] [model=paper|authors] "
              "[trainer=cpu|gpu|ddp]")
        print("  eval   checkpoint=RUN_FOLDER_OR_CKPT [dataset=PATH] [out=DIR]")
        print("  transfer | pose   checkpoint=RUN_FOLDER [see conf/transfer.yaml, conf/pose.yaml]")
        print("  table  EVAL_FOLDER... [out=DIR] [--json]   (one Table 1 over several evaluations; "
              "default out=outputs/table)")
        return 0
    if argv[0] not in COMMANDS:
        print(f"ngmodel: error: unknown command {argv[0]!r}; commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    from ngdata.cli_errors import run_guarded

    return run_guarded(f"ngmodel {argv[0]}", COMMANDS[argv[0]], argv[1:])


if __name__ == "__main__":
    sys.exit(main())
