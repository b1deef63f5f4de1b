"""Training diagnostics that need more than a batch: the train-row Chamfer distances during training.

The evaluation's train row scores a few training scenes per hand with their *trained* codes, so it
measures fitting, not generalisation. :class:`TrainChamfer` computes the same row (the paper's
protocol: uniform queries in the unit ball, predicted SDF < threshold, against the rendered clouds)
every ``every`` epochs and after the last, with fewer queries than the evaluation's million by
default, logs it to TensorBoard (``train_chamfer/*``) and keeps it for ``metrics.json``, so a run
whose hands do not fit shows it before its evaluation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import lightning as L
import numpy as np
import torch

log = logging.getLogger(__name__)


@dataclass
class DiagnoseConf:
    """``diagnose.*``: the train-row Chamfer during training."""

    chamfer: bool = True  # after the last epoch (and every ``chamfer_every``); false: never
    chamfer_every: int = 0  # epochs between train-row Chamfer rows (0: after the last epoch only)
    queries: int = 200_000  # uniform queries in the unit ball (the evaluation uses 1,000,000)
    scenes_per_hand: int = 3  # the first training scenes of each hand, as the evaluation's train row
    threshold: float = 1e-4  # predicted SDF below this counts as on or inside (the evaluation's)
    seed: int = 0


def train_row_clouds(dataset, object_name: str, table, scenes_per_hand: int) -> list[dict]:
    """The evaluation's train-row scenes (the first ``scenes_per_hand`` of each hand in ``table``) with
    their rendered object and hand clouds (normalised units)."""
    from ngdata.store import Dataset, open_dataset

    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    obj = ds.object(object_name)
    hand_ids = table.hand.cpu().numpy()
    rows = []
    for h, name in enumerate(table.hands):
        for k in np.flatnonzero(hand_ids == h)[:scenes_per_hand]:
            pts, _, lab = obj.hand(name).cloud(int(table.index[k]))
            rows.append({"scene": int(k), "hand": name, "object_cloud": pts[lab == 0], "hand_cloud": pts[lab > 0]})
    return rows


def train_row_chamfer(module, rows: list[dict], queries: np.ndarray, threshold: float) -> dict[str, float]:
    """Mean Chamfer (x1e-3, the paper's protocol) over ``rows`` with the module's trained codes:
    ``cd_object`` and ``cd_<hand>`` per hand (a scene with no query predicted inside is left out)."""
    from ngmodel.evaluate import inside_chamfers, predict_sdf

    was_training = module.training
    module.eval()
    per = []
    with torch.no_grad():
        for r in rows:
            z = module.codes.weight[r["scene"]].detach().float()
            f = predict_sdf(module, z, queries)
            per.append((r["hand"], inside_chamfers(queries, f[:, 0], f[:, 1], r["object_cloud"], r["hand_cloud"],
                                                   threshold)))
    module.train(was_training)

    def mean(vals):
        ok = [v for v in vals if np.isfinite(v)]
        return float(np.mean(ok)) if ok else float("nan")

    out = {"cd_object": mean([c["cd_object"] for _, c in per])}
    for name in dict.fromkeys(h for h, _ in per):
        out[f"cd_{name}"] = mean([c["cd_hand"] for h, c in per if h == name])
    return out


class TrainChamfer(L.Callback):
    """The train-row Chamfer every ``conf.chamfer_every`` epochs and after the last (rank 0 only);
    ``history`` holds ``{"epoch": E, "cd_object": .., "cd_<hand>": ..}`` rows."""

    def __init__(self, conf: DiagnoseConf, rows: list[dict]):
        from ngmodel.evaluate import uniform_ball

        self.conf, self.rows = conf, rows
        self.queries = uniform_ball(conf.queries, conf.seed)
        self.history: list[dict] = []

    def _row(self, trainer, module, epochs_done: int) -> None:
        if trainer.global_rank != 0 or (self.history and self.history[-1]["epoch"] == epochs_done):
            return
        row = {"epoch": epochs_done, **train_row_chamfer(module, self.rows, self.queries, self.conf.threshold)}
        self.history.append(row)
        exp = getattr(trainer.logger, "experiment", None)
        if exp is not None and hasattr(exp, "add_scalar"):
            for k, v in row.items():
                if k != "epoch":
                    exp.add_scalar(f"train_chamfer/{k[3:]}", v, global_step=trainer.global_step)
        log.info("train-row Chamfer at epoch %d (x1e-3, %d queries): %s", row["epoch"], self.conf.queries,
                 ", ".join(f"{k[3:]} {v:.2f}" for k, v in row.items() if k != "epoch"))

    def on_train_epoch_end(self, trainer, module) -> None:
        every, done = self.conf.chamfer_every, trainer.current_epoch + 1  # the epoch that just ended, counted
        if every > 0 and done % every == 0:
            self._row(trainer, module, done)

    def on_train_end(self, trainer, module) -> None:
        self._row(trainer, module, trainer.current_epoch)
