"""Table 5 machinery: parameter counts as the paper counts them and forward FLOPs per control step."""

import pytest

from strnet.evaluation.complexity import complexity_row, table5_markdown
from strnet.evaluation.methods import METHODS, build_method_policy


def test_strnet_encoder_counts_as_the_paper():
    row = complexity_row(build_method_policy("strnet", image_size=[32, 32]), num_samples=2)
    assert row["params_encoder_paper"] == 11_826_898  # the paper's "11.83M"
    assert row["params_encoder"] == 9_264_898
    assert 0 < row["flops_encoder_trunks"] < row["flops_encoder"]
    # The control step encodes once, predicts the distance and runs 10 denoiser steps for 2 samples.
    assert row["flops_control_step"] >= row["flops_encoder"] + 10 * 2 * row["flops_denoiser"]


@pytest.mark.parametrize("name", [m.name for m in METHODS])
def test_every_method_has_a_row(name):
    row = complexity_row(build_method_policy(name, cpu_preset=True), num_samples=2)
    row["method"] = name
    assert row["flops_encoder"] > 0 and row["params_total"] > 0
    assert (row["flops_denoiser"] is None) == (name == "vint")  # ViNT regresses its waypoints
    assert name in table5_markdown([row])
