"""The ``ngdata`` command line: thin wiring over the library.

Plain commands (argparse): ``hands``, ``objects``, ``object``, ``hand``, ``grasp-sheet``, ``validate``,
``info``, ``pack``, ``fetch-wheels``.
Hydra apps (``key=value`` overrides, multirun): ``demo``, ``sample``, ``build``.
Every command runs inside the error boundary of :mod:`ngdata.cli_errors`: bad input is one line on stderr
and exit code 2 (docs/errors.md).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from ngdata.errors import NgDataError

log = logging.getLogger("ngdata")


def _print_table(rows: list[dict], keys: list[str]) -> None:
    widths = {k: max(len(k), *(len(str(r[k])) for r in rows)) for k in keys}
    print("  ".join(k.ljust(widths[k]) for k in keys))
    for r in rows:
        print("  ".join(str(r[k]).ljust(widths[k]) for k in keys))


def cmd_hands(args) -> int:
    from ngdata.facts import hand_entry
    from ngdata.hands import list_hands

    rows = [hand_entry(n) for n in list_hands()]
    if args.json:
        args.emit(rows)
    else:
        _print_table([{**r, "links": len(r["links"]), "source": f"{r['source']['package']} {r['source']['version']}"}
                      for r in rows], ["name", "dof", "links", "source", "license"])
    return 0


def cmd_objects(args) -> int:
    from ngdata.objects import list_objects

    rows = list_objects()
    if args.all is False:
        rows = [r for r in rows if r["paper"]]
    if args.json:
        args.emit(rows)
    else:
        _print_table(rows, ["name", "id", "paper", "license"])
        if not args.all:
            print("(the paper's seven objects; --all lists every YCB object)")
    return 0


def check_png(path: str | None, what: str = "--png") -> str | None:
    """A picture's path, checked before anything is drawn: a file name ending .png (not an existing folder),
    in a folder that is or can be made (missing parent folders are created) and written in."""
    if path is None:
        return None
    from ngdata.paths import check_out_dir

    p = Path(path).expanduser()
    if p.is_dir():
        raise NgDataError(f"{what} {path}: a folder; give the picture's file name, e.g. {p / 'picture.png'}")
    if p.suffix.lower() != ".png":
        raise NgDataError(f"{what} {path}: the picture is a PNG file: give a name ending .png")
    try:
        check_out_dir(p.parent, what)  # a path through a file, a folder this user cannot write in
    except NgDataError as exc:  # its message names the folder as `what=FOLDER: ...`: name the picture instead
        reason = str(exc).split(": ", 1)[-1]
        raise NgDataError(f"{what} {path}: {reason if 'is a file' in reason else f'{p.parent}: {reason}'}") from None
    return path


def cmd_object(args) -> int:
    from ngdata.objects import load_object
    from ngdata.render import PALETTE, render_views, save_png

    check_png(args.png)
    obj = load_object(args.name, unit=args.unit)
    facts = obj.facts()
    if args.png:
        save_png(render_views([(obj.mesh, PALETTE["object"])], title=f"{obj.name} ({obj.source})"), args.png)
        facts["png"] = args.png
    if args.json:
        args.emit(facts)
    else:
        print(f"{facts['name']} ({facts['source']})")
        print(f"  extents   {' x '.join(f'{x:.4f}' for x in facts['extents_m'])} m")
        print(f"  volume    {facts['volume_m3']:.4e} m^3")
        print(f"  watertight {facts['watertight']} (input {facts['watertight_input']}), "
              f"repaired {facts['repaired']} ({facts['repair_method']})")
        print(f"  deviation mean {facts['deviation_m']['mean_m']:.2e} m, max {facts['deviation_m']['max_m']:.2e} m")
        if args.png:
            print(f"  picture   {args.png}")
    return 0


def cmd_hand(args) -> int:
    import numpy as np

    from ngdata.hands import load_hand
    from ngdata.render import hand_scene, render_views, save_png

    check_png(args.png)
    hand = load_hand(args.name)
    if args.q in ("open", "mid", "closed"):
        q = hand.preset(args.q)
    else:
        try:
            q = np.array([float(x) for x in args.q.split(",")])
        except ValueError as exc:
            raise NgDataError(f"--q {args.q!r}: expected open, mid, closed or comma-separated numbers") from exc
    facts = hand.facts(q)
    if args.png:
        save_png(render_views(hand_scene(hand, hand.check_q(q)[0]), title=f"{hand.name}: q={args.q}"), args.png)
        facts["png"] = args.png
    if args.json:
        args.emit(facts)
    else:
        print(f"{facts['title']} ({facts['name']}): {facts['dof']} DoF, {len(facts['links'])} links")
        print(f"  source  {facts['source']['package']} {facts['source']['version']}: {facts['source']['file']}")
        print(f"  licence {facts['license']}")
        print(f"  extents {' x '.join(f'{x:.4f}' for x in facts['extents_m'])} m, watertight {facts['watertight']}")
        for name, value in facts["q"].items():
            lo, hi = facts["limits"][name]
            print(f"  {name:32s} {value:+.4f}   [{lo:+.4f}, {hi:+.4f}]")
        if args.png:
            print(f"  picture {args.png}")
    return 0


def cmd_fetch_wheels(args) -> int:
    from ngdata.assets import fetch_wheels
    from ngdata.paths import check_out_dir

    check_out_dir(args.dest, "dest")
    for path in fetch_wheels(args.dest):
        print(path)
    print(f"set NGDATA_WHEELS={args.dest} on the offline machine")
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ngdata", description="NeuralGrasps dataset builder.",
                                epilog="Hydra apps: `ngdata demo [key=value ...]`, `ngdata sample object=NAME hand=NAME n=K seed=S out=DIR` "
                                       "`ngdata build [preset=demo] [key=value ...]` (see conf/demo.yaml, conf/sample.yaml, conf/build.yaml).")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("hands", help="the five hands")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_hands)
    s = sub.add_parser("objects", help="the built-in objects")
    s.add_argument("--json", action="store_true")
    s.add_argument("--all", action="store_true", help="every YCB object, not only the paper's seven")
    s.set_defaults(func=cmd_objects)
    s = sub.add_parser("object", help="facts (and a picture) of an object")
    s.add_argument("name", help="YCB id or name (003_cracker_box, cracker_box) or a mesh file")
    s.add_argument("--unit", choices=["m", "cm", "mm"], default=None, help="unit of a mesh file (default m)")
    s.add_argument("--json", action="store_true")
    s.add_argument("--png", metavar="FILE", help="write a picture (a .png file; missing parent folders are created)")
    s.set_defaults(func=cmd_object)
    s = sub.add_parser("hand", help="facts (and a picture) of a posed hand")
    s.add_argument("name", help="fetch, panda, barrett, allegro or human")
    s.add_argument("--q", default="open", help="open | mid | closed | comma-separated joint values")
    s.add_argument("--json", action="store_true")
    s.add_argument("--png", metavar="FILE", help="write a picture (a .png file; missing parent folders are created)")
    s.set_defaults(func=cmd_hand)
    s = sub.add_parser("grasp-sheet", help="picture of the grasps in DIR (a `ngdata sample` output)")
    s.add_argument("dir", help="folder with grasps.zarr (or the grasps.zarr itself)")
    s.add_argument("--index", type=int, default=None, help="one grasp alone")
    s.add_argument("--png", metavar="FILE", help="output picture, a .png file (default: in DIR; missing parent folders are created)")
    s.set_defaults(func=cmd_grasp_sheet)
    s = sub.add_parser("validate", help="check every invariant of a dataset store (exit 1 naming the first broken array)")
    s.add_argument("path", help="store folder (dataset.zarr) or packed zip")
    s.add_argument("--no-mesh-check", action="store_true", help="skip recomputing SDF signs from the meshes")
    s.set_defaults(func=cmd_validate)
    s = sub.add_parser("info", help="objects, hands, grasp and scene counts per split, sizes of a store")
    s.add_argument("path")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_info)
    s = sub.add_parser("pack", help="write a store as one zip with a SHA-256 manifest (for publishing)")
    s.add_argument("path")
    s.add_argument("out", help="output .zip")
    s.add_argument("--overwrite", action="store_true", help="replace an existing OUT (refused without it)")
    s.set_defaults(func=cmd_pack)
    s = sub.add_parser("fetch-wheels", help="download the pinned asset wheels and source archives into DEST "
                                               "(for offline use: NGDATA_WHEELS=DEST)")
    s.add_argument("dest")
    s.set_defaults(func=cmd_fetch_wheels)
    return p


def _precheck_out(argv: list[str]) -> None:
    """A literal ``out=`` on the command line is checked before Hydra makes its run folder there."""
    from ngdata.cli_errors import override_value
    from ngdata.paths import check_out_dir

    out = override_value(argv, "out")
    if out:
        check_out_dir(out)


def _check_names(objects: list[str], hands: list[str]) -> None:
    """Unknown object or hand names (and mesh files that are not there) refused before any picture is drawn."""
    from ngdata.errors import UnknownNameError
    from ngdata.hands import HAND_NAMES
    from ngdata.objects import list_objects, resolve_ycb

    for name in objects:
        key = str(name)
        if Path(key).suffix or "/" in key:
            if not Path(key).is_file():
                raise NgDataError(f"object {key!r}: no such mesh file")
        elif resolve_ycb(key) is None:
            raise UnknownNameError("object", key, [r["name"] for r in list_objects()])
    for name in hands:
        if name not in HAND_NAMES:
            raise UnknownNameError("hand", name, list(HAND_NAMES))


def _demo_app(argv: list[str]) -> int:
    import hydra
    from omegaconf import DictConfig

    from ngdata.cli_errors import HydraStatus, guard_job, run_hydra
    from ngdata.config import CONF_DIR, register_configs
    from ngdata.demo import run_demo
    from ngdata.paths import check_out_dir

    register_configs()
    _precheck_out(argv)
    status = HydraStatus()

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="demo")
    @guard_job("ngdata demo", status)
    def main(cfg: DictConfig) -> None:
        check_out_dir(cfg.out)
        _check_names([*cfg.objects, *([cfg.grasp_object] if cfg.grasp_n else [])], list(cfg.hands))
        summary = run_demo(cfg.out, list(cfg.objects), list(cfg.hands), cfg.image_size, cfg.grasp_object,
                           cfg.grasp_n, cfg.grasp_max_candidates)
        print(f"demo: {len(summary['objects'])} objects, {len(summary['hands'])} hands, grasps for "
              f"{len(summary['grasps'])} hands on {cfg.grasp_object} in {summary['seconds']} s")
        print(f"demo: open {cfg.out}/index.html (or index.md)")

    return run_hydra(main, "ngdata demo", argv, status)


def _sample_app(argv: list[str]) -> int:
    import hydra
    from omegaconf import DictConfig, OmegaConf

    from ngdata.cli_errors import HydraStatus, guard_job, run_hydra
    from ngdata.config import CONF_DIR, register_configs, rewrite_object_override
    from ngdata.paths import check_out_dir
    from ngdata.physics import PhysicsSettings
    from ngdata.sample_app import format_summary, run_sample
    from ngdata.sampler import SamplerSettings

    register_configs()
    argv = rewrite_object_override(argv)  # may raise UnknownNameError
    _precheck_out(argv)
    status = HydraStatus()

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="sample")
    @guard_job("ngdata sample", status)
    def main(cfg: DictConfig) -> None:
        check_out_dir(cfg.out)
        if (Path(cfg.out) / "grasps.zarr").exists() and not cfg.overwrite:
            raise NgDataError(f"out={cfg.out}: holds the grasps of an earlier `ngdata sample` (grasps.zarr); "
                              "use another out=, or overwrite=true to replace them")
        settings = SamplerSettings(**OmegaConf.to_container(cfg.sampler))
        physics = PhysicsSettings(**OmegaConf.to_container(cfg.physics))
        summary = run_sample(cfg.object.name_or_path, cfg.hand.name, cfg.n, cfg.seed, cfg.out, settings, physics,
                             object_unit=cfg.object.unit, select_metric=cfg.select_metric, sheet=cfg.sheet)
        print(format_summary(summary))
        print(f"  wrote {cfg.out}/grasps.zarr, summary.json" + (", sheet.png" if cfg.sheet else ""))

    return run_hydra(main, "ngdata sample", argv, status)


def _build_app(argv: list[str]) -> int:
    import hydra
    from omegaconf import DictConfig, OmegaConf

    from ngdata.build import format_build_summary, run_build
    from ngdata.cli_errors import HydraStatus, guard_job, run_hydra
    from ngdata.config import CONF_DIR, register_configs
    from ngdata.paths import check_out_dir

    register_configs()
    _precheck_out(argv)
    status = HydraStatus()

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="build")
    @guard_job("ngdata build", status)
    def main(cfg: DictConfig) -> None:
        check_out_dir(cfg.out)
        plan = OmegaConf.to_object(cfg)
        summary = run_build(plan, config=OmegaConf.to_container(cfg, resolve=True))
        print(format_build_summary(summary))
        print(f"  check it: ngdata validate {summary['store']}   describe it: ngdata info {summary['store']}")

    return run_hydra(main, "ngdata build", argv, status)


def _check_store_path(path: str) -> None:
    """``validate`` / ``info`` / ``pack`` on a path that is neither a folder nor a zip: one line, before the store
    code runs."""
    import zipfile

    p = Path(path)
    if not p.exists():
        raise NgDataError(f"{path}: no such dataset store (no file or folder there)")
    if p.is_file() and not zipfile.is_zipfile(p):
        raise NgDataError(f"{path}: not a dataset store: a file that is not a zip (a store is a folder "
                          "dataset.zarr or its packed .zip)")


def cmd_validate(args) -> int:
    from ngdata.store import validate

    _check_store_path(args.path)
    problems = validate(args.path, mesh_check=not args.no_mesh_check)
    if problems:
        print(f"ngdata validate: {args.path}: {len(problems)} problem(s); first: {problems[0]}", file=sys.stderr)
        for p in problems[1:10]:
            print(f"  also: {p}", file=sys.stderr)
        return 1
    print(f"{args.path}: valid")
    return 0


def cmd_info(args) -> int:
    from ngdata.store import info

    _check_store_path(args.path)
    d = info(args.path)
    if args.json:
        args.emit(d)
        return 0
    print(f"{d['path']}: {d['schema']} {d['schema_version']}, {'complete' if d['complete'] else 'INCOMPLETE'}, "
          f"{d['size_bytes'] / 2**20:.1f} MiB, {d['scenes']} scenes "
          f"({', '.join(f'{k} {v}' for k, v in d['per_split'].items())})")
    rows = [{"object": o, "hand": h, **{k: v for k, v in s.items() if k != "sim_success_rate"},
             "sim_ok": f"{100 * s['sim_success_rate']:.0f}%"}
            for o, od in d["objects"].items() for h, s in od["hands"].items()]
    _print_table(rows, ["object", "hand", "grasps", "train", "test", "unused", "done", "sim_ok"])
    return 0


def cmd_pack(args) -> int:
    from ngdata.store import pack

    out = pack(args.path, args.out, overwrite=args.overwrite)
    print(f"{out}: {out.stat().st_size / 2**20:.1f} MiB with a SHA-256 manifest")
    return 0


def cmd_grasp_sheet(args) -> int:
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.sample_app import read_grasps
    from ngdata.sheet import grasp_sheet, grasp_view

    check_png(args.png)
    folder = Path(args.dir)
    data = read_grasps(folder if folder.name.endswith(".zarr") else folder / "grasps.zarr")
    attrs = data["attrs"]
    obj = load_object(attrs["object_source"].removeprefix("ycb:"))
    hand = load_hand(attrs["hand"])

    class _G:  # the fields a sheet needs, from the stored arrays
        def __init__(self, k):
            self.T_base, self.q, self.epsilon_l1 = data["T_base"][k], data["q"][k], float(data["epsilon_l1"][k])
            self.sim_success = bool(data["sim_success"][k])

    K = len(data["q"])
    if args.index is not None:
        if not 0 <= args.index < K:
            raise NgDataError(f"--index {args.index}: {args.dir} holds grasps 0..{K - 1}")
        from ngdata.render import save_png

        out = args.png or str(Path(args.dir) / f"grasp_{args.index}.png")
        save_png(grasp_view(obj, hand, data["T_base"][args.index], data["q"][args.index], size=480), out)
    else:
        out = args.png or str(Path(args.dir) / "sheet.png")
        grasp_sheet(obj, hand, [_G(k) for k in range(K)], out)
    print(out)
    return 0


def quiet_asyncio() -> None:
    """Zarr reads chunks in asyncio tasks; where one chunk cannot be decoded, the others are left pending and
    asyncio logs "Task was destroyed but it is pending!" (with the task) for each at exit, after the command's
    own one line. The failure itself is reported (the store's error names the array): those lines are noise."""
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)


HYDRA_APPS = {"demo": _demo_app, "sample": _sample_app, "build": _build_app}


def main(argv: list[str] | None = None) -> int:
    """Every command inside the one error boundary (ngdata/cli_errors.py): bad input is one line on stderr."""
    from ngdata.cli_errors import run_guarded

    argv = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("trimesh").setLevel(logging.ERROR)
    quiet_asyncio()
    if argv and argv[0] in HYDRA_APPS:
        return run_guarded(f"ngdata {argv[0]}", HYDRA_APPS[argv[0]], argv[1:])
    args = _parser().parse_args(argv)  # argparse reports its own usage errors (exit 2)
    return run_guarded(f"ngdata {args.command}", _run_command, args)


def _run_command(args) -> int:
    if getattr(args, "json", False):
        from ngdata.jsonout import json_stdout

        with json_stdout() as emit:  # everything but the one document goes to stderr
            args.emit = emit
            return args.func(args)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
