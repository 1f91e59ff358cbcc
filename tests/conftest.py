"""Shared fixtures: test threads, test data, and the optional large golden files (helpers: tests/helpers).

The golden fixtures the suite needs ship with the package (`strnet/models/golden_fixtures`, read by
`strnet.models.golden`). The large first-round golden files (full weights and images) are an optional
extra check: the tests that read them run only when STRNET_FIXTURES names their folder.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see strnet/cli.py; must precede importing torch

import pytest  # noqa: E402
import torch  # noqa: E402

# One intra-op thread: the suite's models are small, and the simulator's software renderer (Mesa
# llvmpipe) runs threads of its own; two OpenMP threads on two cores shared with it made single-frame
# inference tens of times slower. STRNET_TEST_THREADS changes it.
torch.set_num_threads(int(os.environ.get("STRNET_TEST_THREADS", "1")))

TEST_DATA = Path(__file__).resolve().parent / "data"
LARGE_FIXTURE_FILES = ("strnet_golden.safetensors", "strnet_sample_trace.safetensors", "nomad_golden.safetensors", "nomad_sample_trace.safetensors")


@pytest.fixture(scope="session")
def large_fixtures_dir() -> Path:
    """The folder of the large golden files; skipped unless STRNET_FIXTURES is set, an error if it lacks them."""
    folder = os.environ.get("STRNET_FIXTURES")
    if not folder:
        pytest.skip("optional extra check on the large golden files: set STRNET_FIXTURES to their folder")
    missing = [name for name in LARGE_FIXTURE_FILES if not (Path(folder) / name).is_file()]
    if missing:
        raise FileNotFoundError(f"STRNET_FIXTURES={folder} lacks {missing}; unset it to run without the large files")
    return Path(folder)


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


@pytest.fixture(scope="session")
def golden_case():
    """name -> (policy with the fixture's regenerated weights, regenerated inputs, the file), loaded once.

    A test that changes the policy must put it back.
    """
    from strnet.models import golden

    cache: dict[str, tuple] = {}

    def load(name: str):
        if name not in cache:
            fixture = golden.read_golden(name)
            policy, inputs = golden.load_golden_policy(fixture)
            cache[name] = (policy, inputs, fixture)
        return cache[name]

    return load


@pytest.fixture(scope="module")
def one_thread():
    """Run a test module's torch work on one thread (`pytestmark = pytest.mark.usefixtures("one_thread")`).

    On the shared 2-core CI box several test processes run at once, and PyTorch's intra-op threads
    oversubscribe the cores: single-frame inference gets ~100x slower. One thread is stable, whatever
    STRNET_TEST_THREADS sets for the other modules.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
