"""How much of the action labels the images hold: a plain regression from stacked images.

Trains the light trunk (`convnet-small`, BatchNorm; `--trunk` names another) and an MLP to regress
the 8 label waypoints directly (MSE on action samples, AdamW) from the images of a run's training
split stacked as channels, then scores the end point on the run's test split:

    python benchmarks/action_information.py runs/strnet_3k --inputs context   # the c + 1 context frames
    python benchmarks/action_information.py runs/strnet_3k --inputs goal      # current frame + goal
    python benchmarks/action_information.py runs/strnet_3k --inputs all       # context frames + goal
    python benchmarks/action_information.py runs/strnet_3k --inputs goal --trunk convnet-small-2x2
    python benchmarks/action_information.py runs/strnet_3k --inputs goal --target distance

With `--target distance` it regresses the temporal-distance label instead (every sample, negatives
included, as the distance head sees them) and prints its R^2 and Spearman correlation on the test
samples: how much of the localisation signal the images hold. `--image-size W H` overrides the run's
image size (the data's frames are resized to it), so one dataset rendered large compares sizes.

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
from scipy.stats import spearmanr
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
    """A trunk and an MLP from stacked images to `outputs` values."""

    def __init__(self, in_channels: int, outputs: int, trunk: str = "convnet-small") -> None:
        super().__init__()
        self.trunk = build_trunk(trunk, in_channels, group_norm=False, dropout=False)
        self.head = nn.Sequential(nn.Linear(self.trunk.num_features, 256), nn.ReLU(), nn.Linear(256, outputs))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(images))


def training_loss(model: nn.Module, batch: dict, inputs: str, target: str) -> torch.Tensor:
    """MSE on the action samples' waypoints, or on every sample's distance label."""
    prediction = model(stack(batch, inputs))
    if target == "distance":
        return ((prediction[:, 0] - batch["distance"].float()) ** 2).mean()
    keep = batch["action_mask"]
    error = ((prediction.view(len(keep), -1, 2) - batch["actions"][..., :2]) ** 2).mean(dim=(1, 2))
    return (error * keep).sum() / keep.sum().clamp(min=1)


def predict(model: nn.Module, loader: DataLoader, inputs: str) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The model's outputs over `loader` in eval mode, and the labels they are scored against."""
    model.eval()
    outputs, labels = [], {key: [] for key in ("actions", "action_mask", "distance")}
    with torch.no_grad():
        for batch in loader:
            outputs.append(model(stack(batch, inputs)))
            for key, values in labels.items():
                values.append(batch[key])
    model.train()
    return torch.cat(outputs), {key: torch.cat(values) for key, values in labels.items()}


def distance_scores(model: nn.Module, loader: DataLoader, inputs: str) -> tuple[float, float]:
    """R^2 and Spearman correlation of the predicted against the labelled distance."""
    outputs, labels = predict(model, loader, inputs)
    pred, label = outputs[:, 0].numpy(), labels["distance"].float().numpy()
    r2 = 1 - ((pred - label) ** 2).mean() / label.var()
    return float(r2), float(spearmanr(pred, label).statistic)


def end_point_r2(model: nn.Module, loader: DataLoader, inputs: str) -> tuple[float, float]:
    """R^2 of the predicted end point over the action samples, and of its lateral coordinate."""
    outputs, labels = predict(model, loader, inputs)
    keep = labels["action_mask"] > 0
    pred = outputs.view(len(outputs), -1, 2)[keep][:, -1]
    label = labels["actions"][keep][:, -1, :2]
    total = 1 - ((pred - label) ** 2).sum(-1).mean() / ((label - label.mean(0)) ** 2).sum(-1).mean()
    lateral = 1 - ((pred[:, 1] - label[:, 1]) ** 2).mean() / label[:, 1].var()
    return float(total), float(lateral)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a strnet training run folder (its config.yaml names the data)")
    parser.add_argument("--inputs", choices=["context", "goal", "all"], default="all")
    parser.add_argument("--target", choices=["actions", "distance"], default="actions")
    parser.add_argument("--trunk", default="convnet-small", help="the image trunk (an obs_encoder name)")
    parser.add_argument("--image-size", type=int, nargs=2, metavar=("W", "H"), help="override the run's image size")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--test-samples", type=int, default=3000, help="random test samples scored")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    raw = yaml.safe_load((args.run / "config.yaml").read_text())
    if args.image_size:
        raw["image_size"] = list(args.image_size)
    config = RunConfig.from_mapping(raw, source=str(args.run))
    train = build_datasets(config.datasets, config.sampling, "train")
    test = build_datasets(config.datasets, config.sampling, "test")
    chosen = np.random.default_rng(args.seed).choice(len(test), min(args.test_samples, len(test)), replace=False)
    test_loader = DataLoader(Subset(test, chosen.tolist()), batch_size=100)
    channels = stack(next(iter(test_loader)), args.inputs).shape[1]
    outputs = 1 if args.target == "distance" else 2 * config.sampling.len_traj_pred
    model = StackedRegressor(channels, outputs, args.trunk)
    optimiser = torch.optim.AdamW(model.parameters(), args.lr)
    loader = DataLoader(train, batch_size=args.batch_size, shuffle=True, generator=torch.Generator().manual_seed(args.seed))
    size = "x".join(str(v) for v in config.sampling.image_size)
    start, step = time.time(), 0
    while step < args.steps:
        for batch in loader:
            loss = training_loss(model, batch, args.inputs, args.target)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            step += 1
            if step % 1000 == 0 or step == args.steps:
                if args.target == "distance":
                    r2, rho = distance_scores(model, test_loader, args.inputs)
                    scores = f"test distance R^2 {r2:.3f}, Spearman {rho:.3f}"
                else:
                    total, lateral = end_point_r2(model, test_loader, args.inputs)
                    scores = f"test end-point R^2 {total:.3f}, lateral R^2 {lateral:.3f}"
                print(f"{args.inputs}, {args.trunk}, {size}: step {step}, {scores} ({time.time() - start:.0f} s)", flush=True)
            if step >= args.steps:
                break


if __name__ == "__main__":
    main()
