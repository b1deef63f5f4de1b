"""One error path for every command (docs/errors.md): bad input is one line on stderr naming the input and
what is wrong, a non-zero exit code, and no traceback, in every plain command and Hydra app of both CLIs.

Two tables: one case per command as the installed script (a subprocess: what a user sees), and more bad
inputs through the same ``main`` in this process (Hydra and torch imported once: the table stays fast)."""

import os
import re

import pytest

from tests.conftest import run_script

#: A line that reports an error (the boundary's, argparse's); every other stderr line must not say "error".
_ERROR_LINE = re.compile(r"error|interrupted", re.IGNORECASE)


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if _ERROR_LINE.search(line)]


def assert_one_line(stderr: str, words: list[str], lines: int = 1) -> None:
    """No traceback; exactly ``lines`` error lines, which hold every one of ``words``."""
    assert "Traceback" not in stderr, stderr[-3000:]
    found = _error_lines(stderr)
    assert len(found) == lines, f"expected {lines} error line(s), got {len(found)}:\n{stderr[-3000:]}"
    text = "\n".join(found)
    for w in words:
        assert w in text, f"{w!r} not in the error line(s): {text}"


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    """Hostile inputs: random bytes, text and an empty file as checkpoints, a torch file that is not a checkpoint,
    a folder with no checkpoint, a file where a folder is needed, a file that is not a zip."""
    import torch

    d = tmp_path_factory.mktemp("bad")
    (d / "rand.ckpt").write_bytes(os.urandom(4096))
    (d / "text.ckpt").write_text("this is not a checkpoint\n")
    (d / "empty.ckpt").write_bytes(b"")
    torch.save({"codes": torch.zeros(2, 3)}, d / "codes.pt")
    (d / "run").mkdir()
    (d / "afile").write_text("a file, not a folder\n")
    (d / "notzip.zip").write_text("not a zip\n")
    _grasps_without_q(d / "noq" / "grasps.zarr")
    big = d / "big.ckpt"
    torch.save({"state_dict": {"w": torch.randn(100_000)}}, big)
    (d / "cut.ckpt").write_bytes(big.read_bytes()[:20000])  # a truncated download
    (d / "half.ckpt").write_bytes(big.read_bytes()[: big.stat().st_size // 2])  # cut at 50 %
    _evil(d)
    (d / "devrun" / "checkpoints").mkdir(parents=True)
    (d / "devrun" / "checkpoints" / "final.ckpt").symlink_to("/dev/zero")
    (d / "dirrun" / "checkpoints" / "final.ckpt").mkdir(parents=True)
    (d / "dev.ckpt").symlink_to("/dev/zero")
    _query_clouds(d)
    for name, text in (("fields", '{"object": 5, "rows": "x"}'), ("cut", '{"object": "cracker_box", "test": {')):
        (d / "tables" / name / "run" / "eval").mkdir(parents=True)
        (d / "tables" / name / "run" / "eval" / "results.json").write_text(text)
    return d


class _Payload:
    """A pickled callable: loading it runs ``touch PWNED`` (what a hostile checkpoint would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _evil(d):
    """Hostile checkpoints whose loading would run code: a raw pickle and a torch zip holding the callable."""
    import pickle

    import torch

    with open(d / "evil.ckpt", "wb") as f:
        pickle.dump(_Payload(d / "PWNED"), f)
    torch.save({"state_dict": {}, "hyper_parameters": _Payload(d / "PWNED")}, d / "evil_zip.ckpt")


def _query_clouds(d):
    """Transfer queries (labelled clouds) that are wrong in one way each."""
    import numpy as np

    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.05, 0.05, (50, 3))
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    lab = np.r_[np.zeros(25, int), np.ones(25, int)]
    nan = pts.copy()
    nan[7] = np.nan
    for name, arrays in (("nan", dict(points=nan)), ("labels", dict(labels=np.full(50, -7))),
                         ("flat", dict(points=pts[:, :2], normals=nrm[:, :2])),
                         ("none", dict(points=pts[:0], normals=nrm[:0], labels=lab[:0])),
                         ("long", dict(normals=3 * nrm)), ("nohand", dict(labels=0 * lab))):
        np.savez(d / f"{name}.npz", **{"points": pts, "normals": nrm, "labels": lab, **arrays})


def _grasps_without_q(path):
    """A `ngdata sample` output whose grasps group lacks its joint values `q`."""
    import numpy as np
    import zarr

    from ngdata.sample_app import GRASPS_SCHEMA, GRASPS_VERSION

    root = zarr.open_group(str(path), mode="w", zarr_format=3)
    root.attrs.update({"schema": GRASPS_SCHEMA, "schema_version": GRASPS_VERSION, "object": "cracker_box",
                       "object_source": "ycb:003_cracker_box", "hand": "panda"})
    for name, data in (("T_base", np.tile(np.eye(4), (2, 1, 1))), ("T_palm", np.tile(np.eye(4), (2, 1, 1))),
                       ("epsilon_l1", np.ones(2)), ("sim_success", np.ones(2, bool))):
        root.create_array(name, data=data)


# (case id, script, argv ("{d}" is the folder of the bad inputs), exit code, words in the error line)
SCRIPT_CASES = [
    ("hands-flag", "ngdata", ["hands", "--bogus"], 2, ["unrecognized arguments: --bogus"]),
    ("objects-flag", "ngdata", ["objects", "--every"], 2, ["unrecognized arguments: --every"]),
    ("object-unknown", "ngdata", ["object", "banana_split"], 2, ["ngdata object: error:", "'banana_split'",
                                                                 "valid objects"]),
    ("hand-q", "ngdata", ["hand", "fetch", "--q", "a,b"], 2, ["ngdata hand: error:", "--q 'a,b'"]),
    ("grasp-sheet-missing", "ngdata", ["grasp-sheet", "{d}/nowhere"], 2, ["ngdata grasp-sheet: error:", "nowhere"]),
    ("validate-missing", "ngdata", ["validate", "{d}/nowhere"], 2, ["{d}/nowhere", "no such dataset store"]),
    ("validate-not-zip", "ngdata", ["validate", "{d}/notzip.zip"], 2, ["notzip.zip", "not a zip"]),
    ("info-not-zip-json", "ngdata", ["info", "{d}/notzip.zip", "--json"], 2, ["ngdata info: error:", "not a zip"]),
    ("pack-missing", "ngdata", ["pack", "{d}/nowhere", "{d}/out.zip"], 2, ["ngdata pack: error:", "nowhere"]),
    ("pack-not-a-store", "ngdata", ["pack", "{d}/run", "{d}/afile"], 2, ["{d}/run: not a Zarr v3 store"]),
    ("fetch-wheels-file", "ngdata", ["fetch-wheels", "{d}/afile"], 2, ["dest={d}/afile", "not a folder"]),
    ("demo-out-file", "ngdata", ["demo", "out={d}/afile"], 2, ["ngdata demo: error: out={d}/afile",
                                                               "an existing file"]),
    ("sample-unknown-object", "ngdata", ["sample", "object=banana_split", "out={d}/s"], 2,
     ["ngdata sample: error:", "unknown object 'banana_split'"]),
    ("build-bad-key", "ngdata", ["build", "foo=1", "out={d}/b"], 2, ["ngdata build: error:", "'foo'", "+foo=1"]),
    ("ngmodel-command", "ngmodel", ["trian"], 2, ["unknown command 'trian'"]),
    ("train-missing-dataset", "ngmodel", ["train", "dataset={d}/nowhere.zarr", "out={d}/t"], 2,
     ["ngmodel train: error: dataset={d}/nowhere.zarr", "no such file"]),
    ("eval-random-checkpoint", "ngmodel", ["eval", "checkpoint={d}/rand.ckpt", "hydra.run.dir={d}/log"], 2,
     ["ngmodel eval: error: checkpoint={d}/rand.ckpt: not a checkpoint"]),
    # ngmodel's apps start in ~8 s each (torch, Lightning): transfer and pose as scripts only in `make test-slow`
    pytest.param("transfer-text-checkpoint", "ngmodel", ["transfer", "checkpoint={d}/text.ckpt",
                 "hydra.run.dir={d}/log"], 2, ["ngmodel transfer: error: checkpoint={d}/text.ckpt: not a checkpoint"],
                 marks=pytest.mark.slow),
    pytest.param("pose-empty-folder", "ngmodel", ["pose", "checkpoint={d}/run", "hydra.run.dir={d}/log"], 2,
                 ["ngmodel pose: error: checkpoint={d}/run: not a checkpoint", "folder without"],
                 marks=pytest.mark.slow),
    ("table-missing", "ngmodel", ["table", "{d}/nowhere", "out={d}/table"], 2, ["ngmodel table: error:", "nowhere"]),
]


def _params(cases):
    """Table rows as pytest params, named by their first field (a row may be a pytest.param with marks)."""
    out = []
    for c in cases:
        values, marks = (c.values, c.marks) if hasattr(c, "values") else (c, ())
        out.append(pytest.param(*values[1:], id=values[0], marks=marks))
    return out


@pytest.mark.parametrize("script,argv,code,words", _params(SCRIPT_CASES))
def test_every_command_reports_bad_input_in_one_line(bad, script, argv, code, words):
    proc = run_script(script, *[a.format(d=bad) for a in argv], cwd=bad)
    assert proc.returncode == code, proc.stderr[-3000:]
    assert_one_line(proc.stderr, [w.format(d=bad) for w in words])
    if "--json" in argv:
        assert proc.stdout == ""


def test_ng_traceback_shows_the_traceback(bad, monkeypatch):
    """NG_TRACEBACK=1: the same bad input re-raised, with its full traceback."""
    monkeypatch.setenv("NG_TRACEBACK", "1")
    proc = run_script("ngdata", "build", "physics.controller=pid", f"out={bad}/tb", cwd=bad)
    assert proc.returncode == 1
    assert "Traceback" in proc.stderr and "physics.controller='pid'" in proc.stderr


def test_a_sweep_reports_each_failing_job_and_exits_non_zero(bad):
    """-m: every failing job prints its own line (naming the job), the sweep goes on, the exit code is 2."""
    proc = run_script("ngdata", "build", "-m", "physics.controller=pid,torque", f"out={bad}/m",
                      f"hydra.sweep.dir={bad}/sweep", cwd=bad)
    assert proc.returncode == 2
    assert_one_line(proc.stderr, ["(job 0: physics.controller=pid", "(job 1: physics.controller=torque",
                                  "not a finger controller"], lines=2)


# (case id, CLI, argv, exit code, words in the error line): the same boundary, called in this process
IN_PROCESS_CASES = [
    ("build-missing-preset", "ngdata", ["build", "preset=nope"], 2, ["ngdata build: error:", "preset/nope", "demo, paper"]),
    ("build-override-syntax", "ngdata", ["build", "objects=["], 2, ["ngdata build: error: override 'objects=['"]),
    ("build-bad-type", "ngdata", ["build", "seed=abc", "out={d}/b"], 2, ["ngdata build: error:", "seed", "'abc'"]),
    ("build-out-under-file", "ngdata", ["build", "out={d}/afile/store"], 2, ["out={d}/afile/store", "is a file"]),
    ("sample-bad-type", "ngdata", ["sample", "n=abc", "out={d}/s"], 2, ["ngdata sample: error:", "n: Value 'abc'"]),
    ("sample-out-file", "ngdata", ["sample", "out={d}/afile"], 2, ["out={d}/afile", "an existing file"]),
    ("sample-unknown-hand", "ngdata", ["sample", "hand=shadow", "out={d}/s"], 2, ["ngdata sample: error:", "shadow"]),
    ("demo-bad-type", "ngdata", ["demo", "image_size=big", "out={d}/demo"], 2, ["image_size", "'big'"]),
    ("demo-unknown-hand", "ngdata", ["demo", "hands=[shadow]", "out={d}/demo"], 2, ["unknown hand 'shadow'"]),
    ("train-default-dataset", "ngmodel", ["train"], 2, ["ngmodel train: error: dataset=", "no such file"]),
    ("train-bad-type", "ngmodel", ["train", "seed=abc"], 2, ["seed", "'abc'"]),
    ("train-missing-group", "ngmodel", ["train", "trainer=tpu"], 2, ["trainer/tpu", "cpu"]),
    ("train-out-file", "ngmodel", ["train", "out={d}/afile"], 2, ["ngmodel train: error: out={d}/afile"]),
    ("eval-empty-checkpoint", "ngmodel", ["eval", "checkpoint={d}/empty.ckpt"], 2, ["not a checkpoint: an empty file"]),
    ("eval-missing-checkpoint", "ngmodel", ["eval", "checkpoint={d}/nowhere.ckpt"], 2,
     ["checkpoint={d}/nowhere.ckpt: not a checkpoint: no such file"]),
    ("eval-torch-file", "ngmodel", ["eval", "checkpoint={d}/codes.pt"], 2,
     ["checkpoint={d}/codes.pt: not a checkpoint of `ngmodel train`"]),
    ("eval-bad-key", "ngmodel", ["eval", "chamfer.querys=10"], 2, ["ngmodel eval: error:", "querys"]),
    ("eval-out-file", "ngmodel", ["eval", "out={d}/afile"], 2, ["out={d}/afile", "an existing file"]),
    ("transfer-bad-type", "ngmodel", ["transfer", "infer.iterations=many"], 2, ["infer.iterations", "'many'"]),
    ("pose-missing-dataset", "ngmodel", ["pose", "checkpoint={d}/rand.ckpt", "dataset={d}/none.zarr"], 2,
     ["ngmodel pose: error: dataset={d}/none.zarr: no such file"]),
    ("pose-random-checkpoint", "ngmodel", ["pose", "checkpoint={d}/rand.ckpt"], 2,
     ["ngmodel pose: error: checkpoint={d}/rand.ckpt: not a checkpoint"]),
    ("transfer-text-checkpoint", "ngmodel", ["transfer", "checkpoint={d}/text.ckpt"], 2,
     ["ngmodel transfer: error: checkpoint={d}/text.ckpt: not a checkpoint"]),
    ("pack-overwrite-still-checks-the-store", "ngdata", ["pack", "{d}/run", "{d}/afile", "--overwrite"], 2,
     ["ngdata pack: error:", "{d}/run: not a Zarr v3 store"]),
    ("table-out-file", "ngmodel", ["table", "{d}/nowhere", "out={d}/afile"], 2, ["out={d}/afile"]),
    ("object-png-folder", "ngdata", ["object", "cracker_box", "--png", "{d}"], 2, ["--png {d}: a folder"]),
    ("hand-png-not-png", "ngdata", ["hand", "panda", "--png", "{d}/hand.jpg"], 2, ["--png {d}/hand.jpg", "ending .png"]),
    ("grasp-sheet-no-q", "ngdata", ["grasp-sheet", "{d}/noq"], 2, ["ngdata grasp-sheet: error: {d}/noq/grasps.zarr",
                                                                   "missing array 'q'"]),
    ("transfer-nan-cloud", "ngmodel", ["transfer", "checkpoint={d}/rand.ckpt", "cloud={d}/nan.npz", "execute=false"], 2,
     ["ngmodel transfer: error: cloud={d}/nan.npz: points of 1 of the 50 points are not finite"]),
    ("transfer-negative-labels", "ngmodel", ["transfer", "checkpoint={d}/rand.ckpt", "cloud={d}/labels.npz"], 2,
     ["cloud={d}/labels.npz: labels must be whole numbers, 0 for the object and > 0 for the hand"]),
    ("transfer-2d-cloud", "ngmodel", ["transfer", "checkpoint={d}/rand.ckpt", "cloud={d}/flat.npz"], 2,
     ["cloud={d}/flat.npz: points has shape (50, 2); expected (N, 3)"]),
    ("transfer-empty-cloud", "ngmodel", ["transfer", "checkpoint={d}/rand.ckpt", "cloud={d}/none.npz"], 2,
     ["cloud={d}/none.npz: 0 points; at least 10"]),
    ("transfer-long-normals", "ngmodel", ["transfer", "checkpoint={d}/rand.ckpt", "cloud={d}/long.npz"], 2,
     ["cloud={d}/long.npz: 50 of the 50 normals are not of unit length"]),
    ("transfer-no-hand", "ngmodel", ["transfer", "checkpoint={d}/rand.ckpt", "cloud={d}/nohand.npz"], 2,
     ["cloud={d}/nohand.npz: no hand point"]),
    ("transfer-negative-top", "ngmodel", ["transfer", "checkpoint={d}/rand.ckpt", "source=human:3", "top=-3"], 2,
     ["ngmodel transfer: error: top=-3: must be a whole number >= 1"]),
    ("transfer-pose-with-source", "ngmodel", ["transfer", "checkpoint={d}/rand.ckpt", "source=human:3",
                                              "object_pose={d}/afile"], 2,
     ["object_pose={d}/afile with source=human:3: a store grasp is in the object frame already"]),
    ("pose-image-size", "ngmodel", ["pose", "checkpoint={d}/rand.ckpt", "image_size=0"], 2,
     ["ngmodel pose: error: image_size=0: must be a whole number >= 16"]),
    ("pose-negative-noise", "ngmodel", ["pose", "checkpoint={d}/rand.ckpt", "depth_noise_m=-1"], 2,
     ["depth_noise_m=-1.0: must be a finite number >= 0"]),
    ("pose-camera-at-centre", "ngmodel", ["pose", "checkpoint={d}/rand.ckpt", "camera_distance_m=0"], 2,
     ["camera_distance_m=0.0: must be a finite number > 0"]),
    ("eval-truncated-checkpoint", "ngmodel", ["eval", "checkpoint={d}/cut.ckpt"], 2,
     ["ngmodel eval: error: checkpoint={d}/cut.ckpt: not a checkpoint", "truncated or damaged"]),
    ("eval-half-checkpoint", "ngmodel", ["eval", "checkpoint={d}/half.ckpt"], 2,
     ["checkpoint={d}/half.ckpt: not a checkpoint of `ngmodel train`: truncated or damaged (not a complete zip "
      "archive)"]),
    ("eval-pickled-callable", "ngmodel", ["eval", "checkpoint={d}/evil.ckpt"], 2,
     ["checkpoint={d}/evil.ckpt: not a checkpoint of `ngmodel train`: it holds Python objects",
      "(refused: loading would run code)"]),
    ("eval-pickled-callable-zip", "ngmodel", ["eval", "checkpoint={d}/evil_zip.ckpt"], 2,
     ["checkpoint={d}/evil_zip.ckpt", "(refused: loading would run code)"]),
    ("transfer-pickled-callable", "ngmodel", ["transfer", "checkpoint={d}/evil.ckpt"], 2,
     ["(refused: loading would run code)"]),
    ("eval-run-final-dev-zero", "ngmodel", ["eval", "checkpoint={d}/devrun"], 2,
     ["checkpoint={d}/devrun: not a checkpoint: {d}/devrun/checkpoints/final.ckpt is not a regular file "
      "(a character device, a symlink to /dev/zero)"]),
    ("eval-run-final-folder", "ngmodel", ["eval", "checkpoint={d}/dirrun"], 2,
     ["checkpoint={d}/dirrun: not a checkpoint: {d}/dirrun/checkpoints/final.ckpt is a folder"]),
    ("eval-dev-zero", "ngmodel", ["eval", "checkpoint={d}/dev.ckpt"], 2, ["is not a regular file (a character device"]),
    ("build-cyrillic-unquoted", "ngdata", ["build", "objects=[/tmp/Коробка.stl]"], 2,
     ["override 'objects=[/tmp/Коробка.stl]'", "quote the value", "'objects=[\"/path with spaces.stl\"]'"]),
    ("eval-zero-lr", "ngmodel", ["eval", "checkpoint={d}/rand.ckpt", "infer.lr=0"], 2,
     ["ngmodel eval: error: infer.lr=0.0: must be a finite number > 0"]),
    ("train-zero-latent", "ngmodel", ["train", "latent.dim=0"], 2, ["ngmodel train: error: latent.dim=0: must be a "
                                                                   "whole number >= 1"]),
    ("train-odd-samples", "ngmodel", ["train", "data.samples=3"], 2, ["data.samples=3: must be an even number"]),
    ("train-dropout-one", "ngmodel", ["train", "model.dropout=1.0"], 2, ["model.dropout=1.0: must be a probability"]),
    ("table-not-results", "ngmodel", ["table", "{d}/tables/fields", "out={d}/table"], 2,
     ["ngmodel table: error: {d}/tables/fields/run/eval/results.json: not an evaluation results.json",
      "'object' is 5"]),
    ("table-truncated-results", "ngmodel", ["table", "{d}/tables/cut", "out={d}/table"], 2,
     ["{d}/tables/cut/run/eval/results.json: not valid JSON, truncated or damaged"]),
    ("sample-negative-seed", "ngdata", ["sample", "seed=-1", "out={d}/s"], 2, ["ngdata sample: error: seed=-1"]),
    ("sample-no-candidates", "ngdata", ["sample", "sampler.max_candidates=0", "out={d}/s"], 2,
     ["sampler.max_candidates=0: must be a whole number >= 1"]),
]


@pytest.mark.parametrize("cli,argv,code,words", _params(IN_PROCESS_CASES))
def test_more_bad_inputs_in_one_line(bad, cli, argv, code, words, capsys, monkeypatch):
    from ngdata.cli import main as ngdata_main
    from ngmodel.cli import main as ngmodel_main

    monkeypatch.chdir(bad)  # Hydra's default log folders land here
    main = ngdata_main if cli == "ngdata" else ngmodel_main
    assert main([a.format(d=bad) for a in argv]) == code
    assert_one_line(capsys.readouterr().err, [w.format(d=bad) for w in words])
    assert (bad / "afile").read_text() == "a file, not a folder\n"  # a refused command changed nothing


def test_a_pickled_callable_never_runs(bad, capsys, monkeypatch):
    """Every command that reads a checkpoint refuses a pickled callable without running it."""
    from ngmodel.cli import main as ngmodel_main

    monkeypatch.chdir(bad)
    for argv in (["eval", f"checkpoint={bad}/evil.ckpt"], ["eval", f"checkpoint={bad}/evil_zip.ckpt"],
                 ["pose", f"checkpoint={bad}/evil_zip.ckpt"], ["eval", f"checkpoint={bad}/rand.ckpt",
                                                                 f"codes={bad}/evil.ckpt"]):
        assert ngmodel_main(argv) == 2
        assert_one_line(capsys.readouterr().err, ["error:"])
        assert not (bad / "PWNED").exists(), argv
    from ngmodel.errors import NgModelError
    from ngmodel.evaluate import read_torch_file

    for what in ("resume", "codes"):
        with pytest.raises(NgModelError, match="refused: loading would run code"):
            read_torch_file(bad / "evil_zip.ckpt", what)
    assert not (bad / "PWNED").exists()


def _script(name: str) -> str:
    import shutil
    import sys
    from pathlib import Path

    return str(Path(sys.executable).parent / name) if (Path(sys.executable).parent / name).exists() \
        else shutil.which(name)


def test_an_encoding_without_the_character_escapes_it(tmp_path):
    """PYTHONIOENCODING=ascii and a non-ASCII path: the one line, the path escaped, no UnicodeEncodeError."""
    import subprocess

    env = {**os.environ, "PYTHONIOENCODING": "ascii"}
    proc = subprocess.run([_script("ngdata"), "validate", str(tmp_path / "Коробка.zarr")], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=300, errors="replace")
    assert proc.returncode == 2, proc.stderr
    assert_one_line(proc.stderr, ["\\u041a\\u043e", "no such dataset store"])
    assert "UnicodeEncodeError" not in proc.stderr


def test_a_closed_pipe_ends_quietly_and_a_full_disk_names_stdout(tmp_path):
    """`| head`: no line, exit 141 (docs/errors.md); stdout on a full disk (/dev/full): the line names stdout."""
    import subprocess

    prog = ("import sys\nfrom ngdata.cli_errors import run_guarded\n"
            "def many():\n    for i in range(200000):\n        print('line', i)\n"
            "sys.exit(run_guarded('prog', many))\n")
    proc = subprocess.Popen([__import__("sys").executable, "-c", prog], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=tmp_path)
    proc.stdout.readline()
    proc.stdout.close()  # the reader stops, as head does
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert err == "", err
    if os.path.exists("/dev/full"):
        with open("/dev/full", "w") as full:
            proc = subprocess.run([_script("ngdata"), "hands"], stdout=full, stderr=subprocess.PIPE, text=True,
                                  cwd=tmp_path, timeout=300)
        assert proc.returncode == 2
        assert_one_line(proc.stderr, ["ngdata hands: error: stdout: No space left on device"])


def test_the_mapping_of_exceptions_to_exit_codes(capsys, monkeypatch):
    """The boundary itself: bad input 2, interrupted 130, a bug 1 with a pointer to NG_TRACEBACK."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from ngdata.cli_errors import run_guarded
    from ngdata.errors import NgDataError

    def raises(exc):
        def fn():
            raise exc
        return fn

    def strict_key():
        cfg = OmegaConf.create({"a": 1})
        OmegaConf.set_struct(cfg, True)
        return cfg.b

    monkeypatch.delenv("NG_TRACEBACK", raising=False)
    cases = [(raises(NgDataError("n=0: ask for at least one grasp")), 2, "prog: error: n=0: ask for at least one"),
             (raises(PermissionError(13, "Permission denied", "/x/y")), 2, "prog: error: /x/y: Permission denied"),
             (raises(FileNotFoundError(2, "No such file or directory", "/x/z")), 2, "/x/z: No such file"),
             (strict_key, 2, "prog: error: Key 'b' is not in struct"),
             (raises(KeyboardInterrupt()), 130, "prog: interrupted"),
             (raises(ZeroDivisionError("division by zero")), 1,
              "prog: internal error: ZeroDivisionError: division by zero (set NG_TRACEBACK=1 to see the traceback)"),
             (lambda: 0, 0, None), (lambda: None, 0, None)]
    for fn, code, line in cases:
        assert run_guarded("prog", fn) == code
        err = capsys.readouterr().err
        assert (err.strip() == "" if line is None else err.count("\n") == 1 and line in err), err
    monkeypatch.setenv("NG_TRACEBACK", "1")
    with pytest.raises(ZeroDivisionError):
        run_guarded("prog", raises(ZeroDivisionError("division by zero")))
    with pytest.raises(OmegaConfBaseException):
        run_guarded("prog", strict_key)


def test_out_dir_checks(tmp_path, monkeypatch):
    from ngdata.errors import NgDataError
    from ngdata.paths import check_out_dir

    assert check_out_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"  # nothing is created
    assert not (tmp_path / "new").exists()
    (tmp_path / "f").write_text("x")
    with pytest.raises(NgDataError, match="out=.*f: an existing file, not a folder"):
        check_out_dir(tmp_path / "f")
    with pytest.raises(NgDataError, match="f is a file, not a folder"):
        check_out_dir(tmp_path / "f" / "sub")
    monkeypatch.setattr(os, "access", lambda *a, **k: False)  # a folder this user cannot write in
    with pytest.raises(NgDataError, match="eval_out=.*: cannot write in .* \\(permission denied\\)"):
        check_out_dir(tmp_path / "ro", "eval_out")


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes in read-only folders")
def test_a_read_only_out_folder_is_refused_before_any_work(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        proc = run_script("ngdata", "build", f"out={ro}/store", cwd=tmp_path)
        assert proc.returncode == 2
        assert_one_line(proc.stderr, [f"out={ro}/store", "cannot write in"])
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_a_short_chunk_is_reported_in_its_lines_and_nothing_more(tiny_store, tmp_path):
    """A chunk file cut to 2 bytes: validate's problem line, and no "Task was destroyed but it is pending!"
    lines of asyncio after it (zarr's reads of the other chunks left pending)."""
    import shutil

    store = tmp_path / "short.zarr"
    shutil.copytree(tiny_store, store)
    chunk = store / "cracker_box" / "panda" / "contact_map" / "c" / "1" / "0"  # not the first: reads of others pend
    assert chunk.is_file()
    chunk.write_bytes(b"ab")
    proc = run_script("ngdata", "validate", str(store), cwd=tmp_path)
    assert proc.returncode == 1
    lines = proc.stderr.splitlines()
    assert lines[0].startswith(f"ngdata validate: {store}: ") and "cracker_box/panda/contact_map" in lines[0]
    assert all(line.startswith("  also: ") for line in lines[1:]), proc.stderr  # only validate's own lines
    assert "asyncio" not in proc.stderr and "Task was destroyed" not in proc.stderr
