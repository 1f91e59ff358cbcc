"""`init_weights`: a fresh run that starts from a trained policy's weights (fine-tuning)."""

from __future__ import annotations

import pytest
import torch

from helpers.training import tiny_config, write_tiny_dataset

from strnet.loading import load_policy
from strnet.training.checkpoint import load_checkpoint
from strnet.training.config import RunConfig
from strnet.training.trainer import train


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("init")
    data = write_tiny_dataset(root)
    run = train(RunConfig.from_mapping(tiny_config("nomad", data, max_steps=2)), run_dir=root / "first")
    return data, run


def test_a_run_starts_from_the_trained_weights(first_run, tmp_path):
    data, first = first_run
    trained = load_policy(first)  # the EMA weights of the latest checkpoint, what init_weights reads
    # lr 0 keeps the weights where they start, so the second run's checkpoint shows its initial weights.
    config = RunConfig.from_mapping(tiny_config("nomad", data, max_steps=1, lr="1e-12", warmup=False, init_weights=str(first)))
    second = train(config, run_dir=tmp_path / "second")
    saved = load_checkpoint(second)
    for name, value in trained.state_dict().items():
        if value.is_floating_point() and "running" not in name:
            torch.testing.assert_close(saved["model"][name], value, atol=1e-6, rtol=0, msg=name)
    # A run started from scratch with the same seed has other weights.
    fresh = train(RunConfig.from_mapping(tiny_config("nomad", data, max_steps=1, lr="1e-12", warmup=False)), run_dir=tmp_path / "fresh")
    head = next(k for k in trained.state_dict() if k.startswith("dist_pred_net") and k.endswith("weight"))
    assert not torch.allclose(load_checkpoint(fresh)["model"][head], trained.state_dict()[head])


def test_init_weights_refuses_another_architecture_or_shape(first_run, tmp_path):
    data, first = first_run
    with pytest.raises(ValueError, match=r"holds a nomad policy; this run trains vint"):
        train(RunConfig.from_mapping(tiny_config("vint", data, max_steps=1, init_weights=str(first))), run_dir=tmp_path / "a")
    with pytest.raises(ValueError, match=r"differs from this run's in context_size: 1 there, 2 here"):
        train(RunConfig.from_mapping(tiny_config("nomad", data, max_steps=1, context_size=2, init_weights=str(first))),
              run_dir=tmp_path / "b")


def test_init_weights_names_a_missing_or_foreign_path(first_run, tmp_path):
    data, _ = first_run
    with pytest.raises(FileNotFoundError, match=r"init_weights=.*nowhere: not found"):
        train(RunConfig.from_mapping(tiny_config("nomad", data, max_steps=1, init_weights=str(tmp_path / "nowhere"))),
              run_dir=tmp_path / "c")
    (tmp_path / "plain").mkdir()
    with pytest.raises(ValueError, match=r"init_weights=.*plain: not written by strnet train"):
        train(RunConfig.from_mapping(tiny_config("nomad", data, max_steps=1, init_weights=str(tmp_path / "plain"))),
              run_dir=tmp_path / "d")
    with pytest.raises(ValueError, match="init_weights"):
        RunConfig.from_mapping(tiny_config("nomad", data, init_weights=""))


def test_guidance_distillation_trains_from_a_frozen_teacher(first_run, tmp_path, capsys):
    """`distill_guidance` with `init_weights`: the student starts from the teacher, which the run reads
    once and never changes; a missing teacher is an error naming its key."""
    data, first = first_run
    teacher_before = {k: v.clone() for k, v in load_policy(first).state_dict().items()}
    config = RunConfig.from_mapping(tiny_config("nomad", data, max_steps=2, distill_guidance=2, init_weights=str(first)))
    student = train(config, run_dir=tmp_path / "student")
    printed = capsys.readouterr()
    assert "guidance distillation: the teacher" in printed.out + printed.err
    for name, value in load_policy(first).state_dict().items():
        assert value.equal(teacher_before[name]), name
    saved = load_checkpoint(student)["model"]
    changed = [k for k, v in saved.items() if v.is_floating_point() and not torch.allclose(v, teacher_before[k])]
    assert changed  # the student trained
    with pytest.raises(FileNotFoundError, match=r"distill_teacher=.*nowhere: not found"):
        train(RunConfig.from_mapping(tiny_config("nomad", data, max_steps=1, distill_guidance=2, init_weights=str(first),
                                                 distill_teacher=str(tmp_path / "nowhere"))), run_dir=tmp_path / "e")
