"""Typed schemas of ngmodel's Hydra apps (conf/train.yaml, eval.yaml, transfer.yaml, pose.yaml); the model/,
trainer/ and experiment/ groups fill the train schema's fields."""

from __future__ import annotations

from hydra.core.config_store import ConfigStore


def register_configs() -> None:
    from ngdata.config import register_configs as register_ngdata
    from ngmodel.downstream import PoseRunConf, TransferConf
    from ngmodel.evaluate import EvalConf
    from ngmodel.train import TrainConf

    register_ngdata()
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConf)
    cs.store(name="eval_schema", node=EvalConf)
    cs.store(name="transfer_schema", node=TransferConf)
    cs.store(name="pose_schema", node=PoseRunConf)
