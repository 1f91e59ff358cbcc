"""The configuration of a training run (docs/design.md, "Training recipe").

A run is described by one flat mapping in the layout of the reference training YAMLs
(`strnetnew.yaml`, `nomad.yaml`, `vint.yaml`), which load unchanged. `RunConfig.from_mapping` routes
every key to the part that owns it:

* the policy keys (`model_type`, `encoding_size`, `down_dims`, ...) -> `strnet.config.PolicyConfig`;
* the sampling keys (`distance`, `action`, `normalize`, ...) -> `strnet.data.SamplingConfig`, which takes
  `context_size`, `len_traj_pred`, `learn_angle` and `image_size` from the policy config (one source);
* `datasets:` -> one `strnet.data.DatasetConfig` per entry;
* the optimisation and logging keys -> `TrainConfig` below.

Reference keys that configure something this trainer does differently are accepted and listed in
`IGNORED_REFERENCE_KEYS` with the reason; any other unknown key is an error that names it, so a typo
never silently trains with a default.

`key=value` overrides (the command line) are parsed as YAML values and may address nested keys with
dots (`datasets.recon.data_folder=/data/recon`).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from strnet import validation
from strnet.config import CONFIGS, MODEL_TYPES, PolicyConfig, policy_config_from_dict, read_yaml
# Keys of the data pipeline (strnet.data.SamplingConfig / DatasetConfig), defined and validated there.
from strnet.data.config import SAMPLING_KEYS, DatasetConfig, SamplingConfig

# Reference keys we accept but do not use, with the reason (printed once at the start of a run).
IGNORED_REFERENCE_KEYS = {
    "train": "the `strnet train` command always trains",
    "gpu_ids": "use torchrun --nproc_per_node N (and CUDA_VISIBLE_DEVICES) instead of DataParallel",
    "cyclic_period": "only for the reference's 'cyclic' scheduler, which is not supported",
    "plateau_patience": "only for the reference's 'plateau' scheduler, which is not supported",
    "plateau_factor": "only for the reference's 'plateau' scheduler, which is not supported",
    "vision_encoder": "the encoder follows model_type",
    "num_samples": "offline evaluation takes --num-samples",
    "close_far_threshold": "used by the reference's pairwise evaluation, which is not run",
    "pairwise_test_freq": "the reference's pairwise evaluation is not run",
    "wandb_log_freq": "wandb receives the same rows as the CSV log (every print_log_freq steps)",
    "goal_type": "only image goals are supported",
    "load_run": "use `strnet train --resume RUN_DIR`",
    "save_freq": "used by the reference's cVAE loop only; checkpoints follow checkpoint_every and keep_checkpoints",
    "train_params": "the reference merges it only for model_type: cvae (NaviBridger's cVAE prior, `strnet train -c cvae.yaml`)",
}
# Keys that may change when a run is resumed: they do not change what a training step computes.
RESUMABLE_OVERRIDES = {
    "epochs", "max_steps", "max_minutes", "print_log_freq", "image_log_freq", "num_images_log", "eval_freq", "eval_fraction",
    "checkpoint_every", "keep_checkpoints", "num_workers", "use_wandb", "use_tensorboard", "progress_bar",
}
OPTIMIZERS = ("adamw", "adam")
SCHEDULERS = ("cosine", "constant", "step")
SCHEDULE_CLOCKS = ("steps", "minutes")
PRECISIONS = ("auto", "fp32", "bf16", "fp16")
DISTILL_BASES = ("teacher", "noise")


_OWNER = "TrainConfig"


def _fail(key: str, value: Any, expected: str) -> None:
    validation.fail(_OWNER, key, value, expected)


def _number(key: str, value: Any, minimum: float | None = None, maximum: float | None = None) -> float:
    return validation.number(_OWNER, key, value, minimum, maximum)


def _integer(key: str, value: Any, minimum: int) -> int:
    return validation.integer(_OWNER, key, value, minimum)


def _boolean(key: str, value: Any) -> bool:
    return validation.boolean(_OWNER, key, value)


@dataclass
class TrainConfig:
    """Optimisation, checkpointing and logging of a run. Names are the reference keys where one exists.

    `batch_size` is the global batch: under torchrun each of N processes takes batch_size / N.
    `goal_mask_prob=None` means the architecture's default (0.5 for the diffusion policies, 0 for ViNT,
    which cannot mask its goal). The run and its schedule span `max_steps` steps when given, else
    `epochs` epochs; `max_minutes` ends an invocation early (with a checkpoint) when its wall-clock
    budget is spent, without changing the schedule. With `schedule_over: minutes` the schedule spans
    the `max_minutes` of training instead (the lr decays over the run's wall-clock budget, whatever
    number of steps fits in it), and the budget is the run's, counted across resumed invocations.
    """

    batch_size: int = 256
    epochs: int = 100
    lr: float = 1e-4
    # The EfficientNet trunks' lr when set (None: `lr`). Trained from scratch with AdamW at 1e-3 they
    # collapse the condition vector within ~25 steps; at 1e-4 they do not, while the rest learns at `lr`.
    trunk_lr: float | None = None
    optimizer: str = "adamw"
    weight_decay: float | None = None  # None: the optimiser's torch default (AdamW 0.01), as the reference
    clipping: bool = False
    max_norm: float = 1.0
    scheduler: str = "cosine"
    # scheduler "step": x lr_gamma every lr_step optimiser steps (the cVAE prior's `train_params`).
    lr_step: int = 1000
    lr_gamma: float = 1.0
    warmup: bool = True
    warmup_epochs: float = 4
    min_lr: float = 0.0
    # What the schedule's decay spans: "steps" (the run's steps, as the reference) or "minutes" (the
    # run's `max_minutes` of training time, for runs bounded by time).
    schedule_over: str = "steps"
    seed: int = 0
    num_workers: int = 4
    alpha: float = 1e-4
    goal_mask_prob: float | None = None
    # Diffusion policies: (timestep, noise) draws per sample and step, sharing one encoder pass (1: the reference).
    noise_draws: int = 1
    # Diffusion policies: weight of a training-only regression of the clean action deltas from the
    # condition vector (0: off, the reference). Its small head is not part of the policy.
    aux_action_weight: float = 0.0
    # Diffusion policies: weight of a training-only regression of the goal's position in the robot's
    # frame (`goal_pos`, divided by max_dist_cat) from the goal-conditioned condition (0: off, the reference).
    aux_goal_weight: float = 0.0
    # Diffusion policies: guidance distillation (strnet's; 1: off, the reference). Otherwise the noise
    # target of every goal-conditioned sample is base + (G - 1) (eps_goal - eps_masked) of a frozen
    # teacher, base being the teacher's eps_goal (`distill_base: teacher`, its guided prediction) or the
    # drawn noise (`noise`), so that the student samples without guidance as with `--guidance G`.
    distill_guidance: float = 1.0
    distill_base: str = "teacher"
    # The teacher of guidance distillation (a strnet train run folder, checkpoint folder or weights file
    # of the same policy); None: `init_weights`.
    distill_teacher: str | None = None
    # Where the distance head's output starts: "auto" is the middle of the distance label range, a
    # number is that many categories, "none" keeps PyTorch's default (near 0, as the reference).
    distance_bias_init: float | str = "auto"
    # Fine-tuning: a fresh run starts from the weights of a trained policy of the same architecture and
    # shapes (a `strnet train` run folder -> its latest checkpoint, a checkpoint folder -> its EMA weights
    # when it has them, or a weights file); optimiser, schedule, EMA and data order start fresh.
    # None: the weights are initialised as the architecture defines.
    init_weights: str | None = None
    print_log_freq: int = 100
    image_log_freq: int = 1000
    num_images_log: int = 8
    eval_freq: int = 1
    eval_fraction: float = 0.25
    eval_at_start: bool = False
    use_wandb: bool = False
    use_tensorboard: bool = True
    progress_bar: bool = True
    project_name: str = "strnet"
    run_name: str = "run"
    max_steps: int | None = None
    max_minutes: float | None = None
    checkpoint_every: int = 0
    keep_checkpoints: int = 2
    ema: bool = True
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    precision: str = "auto"
    dropout: bool = True
    sync_batchnorm: bool = False
    # The fast training step (strnet.training.fast_step): same mathematics, cheaper kernels. "auto"
    # picks per device (CPU: fast kernels, channels-last, 1 thread on <= 2 cores; CUDA: compile,
    # channels-last); false gives the plain eager step.
    fast_kernels: bool | str = "auto"
    channels_last: bool | str = "auto"
    compile: bool | str = "auto"
    cpu_threads: int | str = "auto"

    def __post_init__(self) -> None:
        self.batch_size = _integer("batch_size", self.batch_size, 1)
        self.epochs = _integer("epochs", self.epochs, 1)
        self.lr = _number("lr", self.lr, minimum=0.0)
        if self.lr <= 0:
            _fail("lr", self.lr, "a positive learning rate")
        if self.trunk_lr is not None:
            self.trunk_lr = _number("trunk_lr", self.trunk_lr, minimum=0.0)
            if self.trunk_lr <= 0:
                _fail("trunk_lr", self.trunk_lr, "a positive learning rate, or null for lr")
        if self.optimizer not in OPTIMIZERS:
            _fail("optimizer", self.optimizer, f"one of {OPTIMIZERS}")
        if self.weight_decay is not None:
            self.weight_decay = _number("weight_decay", self.weight_decay, minimum=0.0)
        self.clipping = _boolean("clipping", self.clipping)
        self.max_norm = _number("max_norm", self.max_norm, minimum=0.0)
        if self.clipping and self.max_norm <= 0:
            _fail("max_norm", self.max_norm, "a positive norm when clipping is true")
        if self.scheduler not in SCHEDULERS:
            _fail("scheduler", self.scheduler, f"one of {SCHEDULERS} (the reference's cyclic and plateau are not supported)")
        self.lr_step = _integer("lr_step", self.lr_step, 1)
        self.lr_gamma = _number("lr_gamma", self.lr_gamma, minimum=0.0, maximum=1.0)
        self.warmup = _boolean("warmup", self.warmup)
        self.warmup_epochs = _number("warmup_epochs", self.warmup_epochs, minimum=0.0)
        self.min_lr = _number("min_lr", self.min_lr, minimum=0.0, maximum=self.lr)
        if self.schedule_over not in SCHEDULE_CLOCKS:
            _fail("schedule_over", self.schedule_over, f"one of {SCHEDULE_CLOCKS}")
        self.seed = _integer("seed", self.seed, 0)
        self.num_workers = _integer("num_workers", self.num_workers, 0)
        self.alpha = _number("alpha", self.alpha, minimum=0.0, maximum=1.0)
        self.noise_draws = _integer("noise_draws", self.noise_draws, 1)
        self.aux_action_weight = _number("aux_action_weight", self.aux_action_weight, minimum=0.0)
        self.aux_goal_weight = _number("aux_goal_weight", self.aux_goal_weight, minimum=0.0)
        if self.goal_mask_prob is not None:
            self.goal_mask_prob = _number("goal_mask_prob", self.goal_mask_prob, minimum=0.0, maximum=1.0)
        if self.distance_bias_init not in ("auto", "none"):
            try:
                self.distance_bias_init = _number("distance_bias_init", self.distance_bias_init)
            except ValueError:
                _fail("distance_bias_init", self.distance_bias_init, '"auto", "none" or a number of distance categories')
        if self.init_weights is not None and (not isinstance(self.init_weights, str) or not self.init_weights):
            _fail("init_weights", self.init_weights, "the path of a strnet train run, checkpoint folder or weights file, or null")
        self.distill_guidance = _number("distill_guidance", self.distill_guidance, minimum=0.0)
        if self.distill_base not in DISTILL_BASES:
            _fail("distill_base", self.distill_base, f"one of {DISTILL_BASES}")
        if self.distill_teacher is not None and (not isinstance(self.distill_teacher, str) or not self.distill_teacher):
            _fail("distill_teacher", self.distill_teacher, "the path of a strnet train run, checkpoint folder or weights file, or null")
        if self.distill_guidance != 1 and self.distill_teacher is None and self.init_weights is None:
            _fail("distill_teacher", self.distill_teacher,
                  f"the teacher's run folder or checkpoint (or init_weights) when distill_guidance={self.distill_guidance:g}")
        for key in ("print_log_freq", "image_log_freq", "num_images_log", "eval_freq", "checkpoint_every"):
            setattr(self, key, _integer(key, getattr(self, key), 0))
        self.keep_checkpoints = _integer("keep_checkpoints", self.keep_checkpoints, 1)
        self.eval_fraction = _number("eval_fraction", self.eval_fraction, minimum=0.0, maximum=1.0)
        for key in ("eval_at_start", "use_wandb", "use_tensorboard", "progress_bar", "ema", "dropout", "sync_batchnorm"):
            setattr(self, key, _boolean(key, getattr(self, key)))
        if self.max_steps is not None:
            self.max_steps = _integer("max_steps", self.max_steps, 1)
        if self.max_minutes is not None:
            self.max_minutes = _number("max_minutes", self.max_minutes, minimum=0.0)
        if self.schedule_over == "minutes" and not self.max_minutes:
            _fail("max_minutes", self.max_minutes, "a positive budget in minutes when schedule_over is minutes")
        self.ema_power = _number("ema_power", self.ema_power, minimum=0.0)
        self.ema_max_decay = _number("ema_max_decay", self.ema_max_decay, minimum=0.0, maximum=1.0)
        if self.precision not in PRECISIONS:
            _fail("precision", self.precision, f"one of {PRECISIONS}")
        for key in ("fast_kernels", "channels_last", "compile"):
            if getattr(self, key) != "auto" and not isinstance(getattr(self, key), bool):
                _fail(key, getattr(self, key), '"auto", true or false')
        if self.cpu_threads != "auto" and (isinstance(self.cpu_threads, bool) or not isinstance(self.cpu_threads, int) or self.cpu_threads < 1):
            _fail("cpu_threads", self.cpu_threads, '"auto" or an integer >= 1')
        for key in ("project_name", "run_name"):
            if not isinstance(getattr(self, key), str) or not getattr(self, key):
                _fail(key, getattr(self, key), "a non-empty string")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class RunConfig:
    """Everything a run needs: the raw mapping (written as config.yaml) and its validated parts."""

    raw: dict[str, Any]
    train: TrainConfig
    policy: PolicyConfig
    sampling: SamplingConfig
    datasets: list[DatasetConfig] = field(default_factory=list)

    @property
    def arch(self) -> str:
        return self.policy.arch

    @property
    def goal_mask_prob(self) -> float:
        if self.train.goal_mask_prob is not None:
            return self.train.goal_mask_prob
        return 0.5 if self.policy.capabilities.goal_masking else 0.0

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], source: str = "config") -> "RunConfig":
        from strnet.data.config import datasets_from_training_config

        raw = copy.deepcopy(dict(raw))
        policy_keys = {f.name for c in CONFIGS.values() for f in dataclasses.fields(c)} | {"model_type", "arch"}
        train_keys = {f.name for f in dataclasses.fields(TrainConfig)}
        known = policy_keys | train_keys | SAMPLING_KEYS | set(IGNORED_REFERENCE_KEYS) | {"datasets"}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(
                f"{source}: unknown key(s) {unknown}. Training keys: {sorted(train_keys)}; data keys: "
                f"{sorted(SAMPLING_KEYS | {'datasets'})}; model keys are those of strnet.config ({sorted(policy_keys)})"
            )
        if raw.get("arch", raw.get("model_type")) not in MODEL_TYPES:
            raise ValueError(f"{source}: model_type={raw.get('model_type')!r} is not one of {sorted(MODEL_TYPES)}")
        policy = policy_config_from_dict(raw, source)
        # A model trained on its own (NaviBridger's cVAE prior) may set training keys from its config, as the
        # reference merges `train_params` over the top-level keys for model_type: cvae.
        train = TrainConfig(**{**{k: v for k, v in raw.items() if k in train_keys}, **policy.train_overrides()})
        # The samples are cut for the policy: context_size, len_traj_pred, learn_angle and image_size are its.
        sampling = SamplingConfig.from_training_config(raw, policy=policy)
        datasets = datasets_from_training_config(raw)
        config = cls(raw=raw, train=train, policy=policy, sampling=sampling, datasets=datasets)
        if not policy.capabilities.goal_masking and config.goal_mask_prob > 0:
            raise ValueError(f"{source}: goal_mask_prob={config.goal_mask_prob} but the {policy.arch} policy "
                             "cannot mask its goal; set goal_mask_prob: 0")
        return config

    def ignored_keys(self) -> dict[str, str]:
        used = {f.name for f in dataclasses.fields(self.policy)}
        return {k: IGNORED_REFERENCE_KEYS[k] for k in self.raw if k in IGNORED_REFERENCE_KEYS and k not in used}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.raw, sort_keys=False)


def parse_overrides(items: Sequence[str]) -> list[tuple[list[str], Any]]:
    """`key=value` strings -> ([key, sub, ...], YAML-parsed value)."""
    parsed = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"override {item!r} is not of the form key=value (nested keys with dots: datasets.recon.train=...)")
        try:
            parsed.append((key.split("."), yaml.safe_load(value) if value != "" else None))
        except yaml.YAMLError as error:
            from strnet.config import yaml_error_summary

            raise ValueError(
                f"override {item!r}: the value {value!r} is not valid YAML ({yaml_error_summary(error)}); "
                "expected a complete YAML value, e.g. key=[1,2] or key=3e-4"
            ) from None
    return parsed


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A copy of `raw` with the `key=value` overrides applied."""
    out = copy.deepcopy(dict(raw))
    for path, value in parse_overrides(overrides):
        node = out
        for part in path[:-1]:
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ValueError(f"override {'.'.join(path)}: {part!r} is not a mapping in the config")
            node = child
        node[path[-1]] = value
    return out


PRESETS_DIR = Path(__file__).with_name("presets")


def preset_names() -> list[str]:
    """The training configs shipped with the package (`strnet train -c NAME`)."""
    return sorted(p.name for p in PRESETS_DIR.glob("*.yaml"))


def resolve_config_path(path: str | Path) -> Path:
    """`path` itself when it exists, else the shipped preset of that name (e.g. cpu_strnet.yaml)."""
    path = Path(path)
    if path.exists() or path.parent != Path("."):
        return path
    for name in (path.name, f"{path.name}.yaml"):
        if (PRESETS_DIR / name).is_file():
            return PRESETS_DIR / name
    raise FileNotFoundError(f"training config {path} not found (shipped presets: {', '.join(preset_names())})")


def load_run_config(path: str | Path, overrides: Sequence[str] = ()) -> RunConfig:
    """Read a training YAML (ours, a reference one or a shipped preset name), apply overrides, validate."""
    path = resolve_config_path(path)
    return RunConfig.from_mapping(apply_overrides(read_yaml(path), overrides), source=str(path))
