"""Shared test helpers: where the golden fixtures live, small seeded inputs."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see strnet/cli.py; must precede importing torch

import pytest  # noqa: E402
import torch  # noqa: E402

# One intra-op thread: the suite's models are small, and the simulator's software renderer (Mesa
# llvmpipe) runs threads of its own; two OpenMP threads on two cores shared with it made single-frame
# inference tens of times slower. STRNET_TEST_THREADS changes it.
DEFAULT_THREADS = torch.get_num_threads()
torch.set_num_threads(int(os.environ.get("STRNET_TEST_THREADS", "1")))

FIXTURES = Path(os.environ.get("STRNET_FIXTURES", Path(__file__).resolve().parents[2] / "shared" / "fixtures"))
TEST_DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    if not (FIXTURES / "strnet_golden.safetensors").is_file():
        raise FileNotFoundError(
            f"golden fixtures not found in {FIXTURES}; set STRNET_FIXTURES to the shared/fixtures folder"
        )
    return FIXTURES


def load_golden(fixtures_dir: Path, name: str) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """(state dict as float32, other tensors) of a golden file."""
    from safetensors.torch import load_file

    data = load_file(str(fixtures_dir / name))
    state = {
        k[len("state_dict."):]: (v.float() if v.is_floating_point() else v)
        for k, v in data.items()
        if k.startswith("state_dict.")
    }
    rest = {k: v for k, v in data.items() if not k.startswith("state_dict.")}
    return state, rest
