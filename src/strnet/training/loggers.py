"""Where a run's numbers go: a CSV file, TensorBoard, and wandb when asked (rank 0 only).

`metrics.csv` is long-format, one row per value: `step,epoch,split,metric,value` (split is `train`
or `val/<dataset>`), so new metrics never change the columns; `pandas.read_csv(...).pivot_table(...)`
gives the wide view. On resume, rows past the resumed step (logged by the interrupted run after its
last checkpoint) are dropped so the file describes one consistent trajectory.
TensorBoard (`torch.utils.tensorboard`) and wandb are imported only when enabled.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any, Mapping

from strnet.outputs import atomic_write_bytes, name_os_error

CSV_FILE = "metrics.csv"
CSV_HEADER = ["step", "epoch", "split", "metric", "value"]


def truncate_csv(path: Path, last_step: int) -> None:
    """Drop the rows of steps after `last_step` (atomic rewrite)."""
    if not path.is_file():
        return
    with path.open(newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if int(row["step"]) <= last_step]
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CSV_HEADER)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(path, out.getvalue().encode())


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    """The rows of a run's metrics.csv with step/epoch as int and value as float."""
    with (Path(run_dir) / CSV_FILE).open(newline="") as handle:
        return [
            {"step": int(r["step"]), "epoch": int(r["epoch"]), "split": r["split"], "metric": r["metric"], "value": float(r["value"])}
            for r in csv.DictReader(handle)
        ]


class RunLogger:
    """Fan-out of scalar rows and images to the enabled sinks; does nothing on ranks other than 0."""

    def __init__(
        self,
        run_dir: Path,
        enabled: bool,
        resume_step: int | None,
        tensorboard: bool,
        wandb_config: Mapping[str, Any] | None,
    ) -> None:
        self.enabled = enabled
        self.run_dir = run_dir
        self._tb = None
        self._wandb = None
        if not enabled:
            return
        path = run_dir / CSV_FILE
        if resume_step is not None:
            truncate_csv(path, resume_step)
        new = not path.is_file()
        self._csv_handle = path.open("a", newline="")
        self._csv = csv.writer(self._csv_handle)
        if new:
            self._csv.writerow(CSV_HEADER)
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            purge = None if resume_step is None else max(resume_step, 0)
            self._tb = SummaryWriter(log_dir=str(run_dir / "tensorboard"), purge_step=purge)
        if wandb_config is not None:
            try:
                import wandb
            except ImportError as error:
                raise RuntimeError("use_wandb is true but wandb is not installed: pip install wandb, or set use_wandb=false") from error
            self._wandb = wandb.init(
                project=wandb_config["project_name"], name=wandb_config["run_name"], config=dict(wandb_config["config"]),
                dir=str(run_dir), resume="allow", id=wandb_config.get("run_id"),
            )

    def scalars(self, step: int, epoch: int, split: str, values: Mapping[str, float]) -> None:
        if not self.enabled:
            return
        try:
            for name, value in values.items():
                self._csv.writerow([step, epoch, split, name, f"{float(value):.9g}"])
            self._csv_handle.flush()
        except OSError as error:  # a full disk names no file
            raise name_os_error(error, self.run_dir / CSV_FILE) from error
        if self._tb is not None:
            for name, value in values.items():
                self._tb.add_scalar(f"{split}/{name}", float(value), step)
        if self._wandb is not None:
            self._wandb.log({f"{split}/{k}": float(v) for k, v in values.items()}, step=step)

    def image(self, step: int, tag: str, path: Path) -> None:
        """Send a saved PNG to TensorBoard and wandb (the file itself stays in images/)."""
        if not self.enabled or (self._tb is None and self._wandb is None):
            return
        import numpy as np
        from PIL import Image

        array = np.asarray(Image.open(path).convert("RGB"))
        if self._tb is not None:
            self._tb.add_image(tag, array, step, dataformats="HWC")
        if self._wandb is not None:
            import wandb

            self._wandb.log({tag: wandb.Image(array)}, step=step)

    def close(self) -> None:
        if not self.enabled:
            return
        self._csv_handle.close()
        if self._tb is not None:
            self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()
