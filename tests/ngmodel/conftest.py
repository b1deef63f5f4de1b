import pytest


@pytest.fixture(scope="session")
def smoke_run(tiny_store, tmp_path_factory):
    """A smoke-trained model of the tiny store (seconds); returns its run folder."""
    from ngmodel.train import run_train
    from tests.ngmodel.test_train import _smoke

    out = tmp_path_factory.mktemp("smoke_run")
    run_train(_smoke(tiny_store, out, "trainer.max_epochs=30"))
    return out
