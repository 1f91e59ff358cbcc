"""`strnet bench --policy` given the run of `strnet train -c cvae.yaml` (NaviBridger's cVAE prior trained on its own, not a
policy) fails before any simulator starts, with an error naming the folder, the model it holds and what bench expects."""

from __future__ import annotations

import pytest
import yaml

import strnet
from strnet.cli import main
from strnet.training import checkpoint as ckpt


@pytest.fixture(scope="module")
def cvae_run(tmp_path_factory):
    """A run folder as the trainer writes it for `model_type: cvae` (checkpoints/step_*/model.safetensors + config)."""
    run = tmp_path_factory.mktemp("cvae_run")
    model = strnet.build_policy("navibridger_cvae", image_size=[32, 32], context_size=2)
    config = model.config.to_dict()
    ckpt.save_checkpoint(run, 0, model.state_dict(), None, {}, yaml.safe_dump(config), config)
    return run


@pytest.mark.parametrize("which", ["run folder", "checkpoint folder", "weights file"])
@pytest.mark.parametrize("batch", ["1", "2"])
def test_bench_refuses_a_cvae_prior_run(cvae_run, tmp_path, capsys, which, batch):
    folder = ckpt.resolve_checkpoint(cvae_run)
    spec = {"run folder": cvae_run, "checkpoint folder": folder, "weights file": folder / ckpt.MODEL_FILE}[which]
    out = tmp_path / "bench"
    code = main(["bench", "--policy", str(spec), "--out", str(out), "--episodes", "1", "--env", "indoor",
                 "--image-size", "32", "32", "--batch-episodes", batch, "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err  # an expected error, not the internal-error exit (70) with a traceback
    assert "Traceback" not in err and "internal error" not in err
    assert f"--policy {spec}: this checkpoint holds a navibridger_cvae model" in err
    assert "not a navigation policy" in err and "navibridger, nomad, strnet, vint" in err
    assert f"prior_policy: cvae, prior_checkpoint: {spec}" in err  # how to use it instead
    assert not out.exists()  # nothing written, no simulator started
