"""How much of the action labels the images hold: a plain regression from stacked images.

Trains the light trunk (`convnet-small`, BatchNorm; `--trunk` names another) and an MLP to regress
the 8 label waypoints directly (MSE on action samples, AdamW) from the images of a run's training
split stacked as channels, then scores the end point on the run's test split:

    python benchmarks/action_information.py runs/strnet_3k --inputs context   # the c + 1 context frames
    python benchmarks/action_information.py runs/strnet_3k --inputs goal      # current frame + goal
    python benchmarks/action_information.py runs/strnet_3k --inputs all       # context frames + goal
    python benchmarks/action_information.py runs/strnet_3k --inputs goal --trunk convnet-small-2x2

It prints the end-point R^2 and the R^2 of the end point's lateral coordinate (where a turn shows)
every 1,000 steps. Set against `strnet eval`'s `cond_endpoint_r2` (the same end point regressed from a
trained policy's condition vector), it tells how much of what the images hold an encoder kept
(docs/design.md, "How much of the action the images hold"). The run folder only supplies the data
and sampling settings (its config.yaml); its weights are not used.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from torch import nn
from torch.utils.data import DataLoader, Subset

from strnet.data.dataset import build_datasets
from strnet.models.trunks import build_trunk
from strnet.training.config import RunConfig


def stack(batch: dict, inputs: str) -> torch.Tensor:
    """The images `inputs` names, stacked as channels: context frames, current frame + goal, or all of them."""
    obs, goal = batch["obs_image"], batch["goal_image"]
    if inputs == "context":
        return obs
    return torch.cat([obs[:, -3:] if inputs == "goal" else obs, goal], dim=1)


class StackedRegressor(nn.Module):
    def __init__(self, in_channels: int, horizon: int, trunk: str = "convnet-small") -> None:
        super().__init__()
        self.horizon = horizon
        self.trunk = build_trunk(trunk, in_channels, group_norm=False, dropout=False)
        self.head = nn.Sequential(nn.Linear(self.trunk.num_features, 256), nn.ReLU(), nn.Linear(256, 2 * horizon))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(images)).view(-1, self.horizon, 2)


def end_point_r2(model: nn.Module, loader: DataLoader, inputs: str) -> tuple[float, float]:
    model.eval()
    predictions, labels = [], []
    with torch.no_grad():
        for batch in loader:
            keep = batch["action_mask"] > 0
            predictions.append(model(stack(batch, inputs))[keep][:, -1])
            labels.append(batch["actions"][keep][:, -1, :2])
    model.train()
    pred, label = torch.cat(predictions), torch.cat(labels)
    total = 1 - ((pred - label) ** 2).sum(-1).mean() / ((label - label.mean(0)) ** 2).sum(-1).mean()
    lateral = 1 - ((pred[:, 1] - label[:, 1]) ** 2).mean() / label[:, 1].var()
    return float(total), float(lateral)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a strnet training run folder (its config.yaml names the data)")
    parser.add_argument("--inputs", choices=["context", "goal", "all"], default="all")
    parser.add_argument("--trunk", default="convnet-small", help="the image trunk (an obs_encoder name)")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--test-samples", type=int, default=3000, help="random test samples scored")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    config = RunConfig.from_mapping(yaml.safe_load((args.run / "config.yaml").read_text()), source=str(args.run))
    train = build_datasets(config.datasets, config.sampling, "train")
    test = build_datasets(config.datasets, config.sampling, "test")
    chosen = np.random.default_rng(args.seed).choice(len(test), min(args.test_samples, len(test)), replace=False)
    test_loader = DataLoader(Subset(test, chosen.tolist()), batch_size=100)
    channels = stack(next(iter(test_loader)), args.inputs).shape[1]
    model = StackedRegressor(channels, config.sampling.len_traj_pred, args.trunk)
    optimiser = torch.optim.AdamW(model.parameters(), args.lr)
    loader = DataLoader(train, batch_size=args.batch_size, shuffle=True, generator=torch.Generator().manual_seed(args.seed))
    start, step = time.time(), 0
    while step < args.steps:
        for batch in loader:
            keep = batch["action_mask"]
            error = ((model(stack(batch, args.inputs)) - batch["actions"][..., :2]) ** 2).mean(dim=(1, 2))
            loss = (error * keep).sum() / keep.sum().clamp(min=1)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            step += 1
            if step % 1000 == 0 or step == args.steps:
                total, lateral = end_point_r2(model, test_loader, args.inputs)
                print(f"{args.inputs}, {args.trunk}: step {step}, test end-point R^2 {total:.3f}, lateral R^2 {lateral:.3f} "
                      f"({time.time() - start:.0f} s)", flush=True)
            if step >= args.steps:
                break


if __name__ == "__main__":
    main()
