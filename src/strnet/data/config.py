"""Dataclass configs of the GNM data pipeline, read from the reference YAML keys and validated on construction.

Two levels, as in the reference training YAML (nomad.yaml, strnetnew.yaml):

* `SamplingConfig`: what every dataset shares: `context_size`, `len_traj_pred`, `learn_angle`,
  `image_size` (width, height), `normalize`, the goal-distance range `distance: {min_dist_cat,
  max_dist_cat}` and the action range `action: {min_dist_cat, max_dist_cat}`. The first four are the
  policy's keys (`POLICY_KEYS`, defined by `strnet.config.PolicyConfig`): a training run's samples
  are cut for its policy, so they are read from the policy's config, never set twice.
* `DatasetConfig`: one entry of the `datasets:` mapping: `data_folder`, `train`, `test`, `end_slack`,
  `goals_per_obs`, `negative_mining`, `waypoint_spacing`; plus two keys of ours, `weight` (sampling
  weight when datasets are mixed) and `metric_waypoint_spacing` (defaults to the value in
  `data_config.yaml` for the dataset's name).

Every value is checked in `__post_init__` with `strnet.validation`; errors name the key, the value and
what is expected.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, Mapping

from strnet import validation
from strnet.config import PolicyConfig

DATA_CONFIG_RESOURCE = "data_config.yaml"

# The policy's keys that say how samples are cut (the policy config is their one source).
POLICY_KEYS = ("context_size", "len_traj_pred", "learn_angle", "image_size")
_SAMPLING_KEYS = {*POLICY_KEYS, "normalize", "context_type", "flip_prob",
                  "far_goal_prob", "far_goal_behind", "passed_goal_prob", "passed_goal_range", "passed_goal_label",
                  "actions_end_at_goal"}
# How a passed goal is labelled (SamplingConfig.passed_goal_label).
PASSED_GOAL_LABELS = ("zero", "behind")
# The sections of a training YAML read as distance ranges: {"min_dist_cat", "max_dist_cat"} each.
_DISTANCE_SECTIONS = {"distance": "", "action": "action"}
# Every top-level key of a training YAML that `SamplingConfig.from_training_config` reads.
SAMPLING_KEYS = frozenset(_SAMPLING_KEYS | set(_DISTANCE_SECTIONS))
_DATASET_KEYS = {
    "data_folder",
    "train",
    "test",
    "end_slack",
    "goals_per_obs",
    "negative_mining",
    "waypoint_spacing",
    "metric_waypoint_spacing",
    "weight",
    "node_pairs",
}


def load_data_config(path: str | Path | None = None) -> dict[str, Any]:
    """The per-dataset constants: the packaged `data_config.yaml`, or the YAML file at `path`."""
    import yaml

    if path is None:
        text = resources.files("strnet.data").joinpath(DATA_CONFIG_RESOURCE).read_text()
        source = f"strnet/data/{DATA_CONFIG_RESOURCE}"
    else:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: data config file not found")
        text, source = path.read_text(), str(path)
    config = yaml.safe_load(text)
    if not isinstance(config, dict):
        raise ValueError(f"{source}: expected a mapping of dataset names, found {type(config).__name__}")
    return config


def metric_waypoint_spacing(name: str, data_config: Mapping[str, Any] | None = None) -> float:
    """`metric_waypoint_spacing` of a named dataset in data_config.yaml.

    Raises:
        KeyError naming the dataset and the known names when it has no entry.
    """
    data_config = load_data_config() if data_config is None else data_config
    entry = data_config.get(name)
    if not isinstance(entry, Mapping) or "metric_waypoint_spacing" not in entry:
        known = sorted(k for k, v in data_config.items() if isinstance(v, Mapping) and "metric_waypoint_spacing" in v)
        raise KeyError(
            f"dataset {name!r} has no metric_waypoint_spacing in data_config.yaml (known: {', '.join(known)}); "
            "set metric_waypoint_spacing in its dataset entry"
        )
    return float(entry["metric_waypoint_spacing"])


def action_stats(data_config: Mapping[str, Any] | None = None) -> dict[str, list[float]]:
    """The action normalisation range {"min": [x, y], "max": [x, y]} from data_config.yaml."""
    data_config = load_data_config() if data_config is None else data_config
    stats = data_config.get("action_stats")
    if not isinstance(stats, Mapping) or "min" not in stats or "max" not in stats:
        raise KeyError("data_config.yaml: action_stats with keys 'min' and 'max' is missing")
    return {"min": [float(v) for v in stats["min"]], "max": [float(v) for v in stats["max"]]}


@dataclass
class SamplingConfig:
    """How samples are cut from trajectories; shared by all datasets of a training run.

    Distances are in *categories*: a goal `d` categories ahead is `d * waypoint_spacing` frames ahead.
    As in the reference, a dataset with waypoint spacing ws uses the last entry of
    range(min_dist_cat, max_dist_cat + 1, ws) as its largest category (the negatives' label and the cap
    of positive goals), and positive goals are at least max(1, min_dist_cat) categories ahead.

    The `POLICY_KEYS` and their defaults are the policy's (`strnet.config.PolicyConfig`); a dataset
    built without a policy (tests, benchmarks) may use smaller images than a policy accepts.
    """

    POLICY_KEYS: ClassVar[tuple[str, ...]] = POLICY_KEYS

    context_size: int = PolicyConfig.context_size
    len_traj_pred: int = PolicyConfig.len_traj_pred
    learn_angle: bool = PolicyConfig.learn_angle
    image_size: tuple[int, int] = PolicyConfig.image_size  # (width, height), as in the reference YAML
    normalize: bool = True  # divide action labels by metric_waypoint_spacing * waypoint_spacing
    normalize_images: bool = True  # ImageNet mean/std on the output images
    min_dist_cat: int = 0
    max_dist_cat: int = 20
    min_action_distance: int = 3
    max_action_distance: int = 20
    context_type: str = "temporal"
    seed: int = 0
    cache_frames: bool = True
    cache_dir: str | None = None
    # Chance that a training sample is mirrored left-right (frames, goal, lateral labels); 0 = the reference.
    flip_prob: float = 0.0
    # Chance that a training sample's goal is a far frame of its own trajectory, labelled as a negative
    # (the largest category, action mask 0): at least `far_goal_behind` categories behind the current
    # frame, or beyond the largest category ahead. 0 = the reference, whose positives are all ahead
    # and within the range (docs/design.md, "Far goals").
    far_goal_prob: float = 0.0
    far_goal_behind: int = 10
    # Chance that a training sample's goal is a frame of its own trajectory 1 .. `passed_goal_range`
    # categories behind the current frame, a goal already passed, action mask 0. 0 = the reference
    # (docs/design.md, "Far goals"). `passed_goal_label` says its distance label: "zero" (the temporal
    # distance clipped at zero) or "behind" (how many categories behind it lies, so that the arg-min
    # over map nodes on both sides of the robot is the nearest node; docs/design.md, "Nodes behind").
    passed_goal_prob: float = 0.0
    passed_goal_range: int = 10
    passed_goal_label: str = "zero"
    # Action labels end at a goal of the sample's own trajectory that lies within the horizon: the poses
    # past the goal frame are replaced by the goal frame's pose, so that the policy learns to close in on
    # a near goal instead of driving on as the trajectory did. False = the reference, whose labels are the
    # next L poses whatever the goal (docs/design.md, "Near misses at the goal").
    actions_end_at_goal: bool = False

    def __post_init__(self) -> None:
        owner = "SamplingConfig"
        validation.integer(owner, "context_size", self.context_size, 0)
        validation.integer(owner, "len_traj_pred", self.len_traj_pred, 1)
        for key in ("learn_angle", "normalize", "normalize_images", "cache_frames", "actions_end_at_goal"):
            validation.boolean(owner, key, getattr(self, key))
        size = tuple(self.image_size) if isinstance(self.image_size, (list, tuple)) else None
        if size is None or len(size) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size):
            validation.fail(owner, "image_size", self.image_size, "[width, height] of positive integers")
        self.image_size = size  # type: ignore[assignment]
        for section, low, high in (("distance", "min_dist_cat", "max_dist_cat"), ("action", "min_action_distance", "max_action_distance")):
            validation.integer(owner, f"{section}.min_dist_cat", getattr(self, low), 0)
            validation.integer(owner, f"{section}.max_dist_cat", getattr(self, high), 0)
            if getattr(self, low) > getattr(self, high):
                validation.fail(owner, f"{section}.min_dist_cat", getattr(self, low), f"at most {section}.max_dist_cat={getattr(self, high)}")
        if self.context_type != "temporal":
            validation.fail(owner, "context_type", self.context_type, "'temporal' (the only one the reference trains)")
        validation.integer(owner, "seed", self.seed, 0)
        if isinstance(self.flip_prob, bool) or not isinstance(self.flip_prob, (int, float)) or not 0 <= self.flip_prob <= 1:
            validation.fail(owner, "flip_prob", self.flip_prob, "a number in [0, 1]")
        self.far_goal_prob = validation.number(owner, "far_goal_prob", self.far_goal_prob, 0, 1)
        self.passed_goal_prob = validation.number(owner, "passed_goal_prob", self.passed_goal_prob, 0, 1)
        validation.integer(owner, "far_goal_behind", self.far_goal_behind, 1)
        validation.integer(owner, "passed_goal_range", self.passed_goal_range, 1)
        if self.passed_goal_label not in PASSED_GOAL_LABELS:
            validation.fail(owner, "passed_goal_label", self.passed_goal_label, f"one of {', '.join(PASSED_GOAL_LABELS)}")
        if self.far_goal_prob + self.passed_goal_prob > 1:
            validation.fail(owner, "passed_goal_prob", self.passed_goal_prob, f"at most 1 - far_goal_prob = {1 - self.far_goal_prob}")
        validation.optional_path(owner, "cache_dir", self.cache_dir)

    @classmethod
    def from_training_config(cls, config: Mapping[str, Any], policy: PolicyConfig | None = None, **overrides: Any) -> "SamplingConfig":
        """Read the sampling keys of a reference training YAML mapping (other keys are ignored).

        The `POLICY_KEYS` come from `policy`, else from the policy the mapping's `model_type` names
        (its keys there, else that architecture's defaults), else from the mapping itself.
        """
        if policy is None and config.get("arch", config.get("model_type")) is not None:
            from strnet.config import policy_config_from_dict

            policy = policy_config_from_dict(dict(config), source="training config")
        kwargs: dict[str, Any] = {key: config[key] for key in _SAMPLING_KEYS if key in config}
        if policy is not None:
            kwargs.update({key: getattr(policy, key) for key in POLICY_KEYS})
        for section, prefix in _DISTANCE_SECTIONS.items():
            if section in config:
                value = config[section]
                if not isinstance(value, Mapping):
                    validation.fail("training config", section, value, "a mapping with min_dist_cat and max_dist_cat")
                unknown = set(value) - {"min_dist_cat", "max_dist_cat"}
                if unknown:
                    raise ValueError(f"training config: unknown key(s) {sorted(unknown)} in {section}; expected min_dist_cat, max_dist_cat")
                if prefix:
                    if "min_dist_cat" in value:
                        kwargs["min_action_distance"] = value["min_dist_cat"]
                    if "max_dist_cat" in value:
                        kwargs["max_action_distance"] = value["max_dist_cat"]
                else:
                    kwargs.update(value)
        if "seed" in config:
            kwargs["seed"] = config["seed"]
        kwargs.update(overrides)
        return cls(**kwargs)


@dataclass
class DatasetConfig:
    """One dataset of a training run: where it lives and how it is sampled.

    `train` and `test` are split folders holding `traj_names.txt` (the reference layout
    `<split_dir>/<dataset>/{train,test}/`); either may be None when the split is not used.
    `node_pairs`: draw the localisation pairs of `strnet.data.node_pairs` instead of the GNM goals.
    """

    name: str
    data_folder: str
    train: str | None = None
    test: str | None = None
    end_slack: int = 0
    goals_per_obs: int = 1
    negative_mining: bool = True
    waypoint_spacing: int = 1
    metric_waypoint_spacing: float | None = None
    weight: float = 1.0
    node_pairs: bool = False
    extra: dict[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        owner = f"dataset {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            validation.fail("DatasetConfig", "name", self.name, "a non-empty string")
        if not isinstance(self.data_folder, (str, Path)) or not str(self.data_folder):
            validation.fail(owner, "data_folder", self.data_folder, "a path")
        for key in ("train", "test"):
            validation.optional_path(owner, key, getattr(self, key), "a split folder path")
        validation.integer(owner, "end_slack", self.end_slack, 0)
        validation.integer(owner, "goals_per_obs", self.goals_per_obs, 1)
        validation.boolean(owner, "negative_mining", self.negative_mining)
        validation.integer(owner, "waypoint_spacing", self.waypoint_spacing, 1)
        if self.metric_waypoint_spacing is None:
            self.metric_waypoint_spacing = metric_waypoint_spacing(self.name)
        spacing = self.metric_waypoint_spacing
        if isinstance(spacing, (str, bool)) or not isinstance(spacing, (int, float)):
            validation.fail(owner, "metric_waypoint_spacing", spacing, "a positive number of metres")
        self.metric_waypoint_spacing = validation.number(owner, "metric_waypoint_spacing", spacing, positive=True)
        if isinstance(self.weight, (str, bool)) or not isinstance(self.weight, (int, float)):
            validation.fail(owner, "weight", self.weight, "a positive number")
        self.weight = validation.number(owner, "weight", self.weight, positive=True)
        validation.boolean(owner, "node_pairs", self.node_pairs)
        if self.extra:
            raise ValueError(f"{owner}: unknown key(s) {sorted(self.extra)}; known keys: {', '.join(sorted(_DATASET_KEYS))}")

    def split_folder(self, split: str) -> Path:
        """The split folder for 'train' or 'test'."""
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        folder = getattr(self, split)
        if folder is None:
            raise ValueError(f"dataset {self.name!r} has no {split!r} split folder configured")
        return Path(folder)

    @classmethod
    def from_mapping(cls, name: str, entry: Mapping[str, Any]) -> "DatasetConfig":
        """Build from one `datasets:` entry of a reference training YAML."""
        if not isinstance(entry, Mapping):
            validation.fail(f"dataset {name!r}", "entry", entry, "a mapping of keys")
        known = {f.name for f in fields(cls)} - {"name", "extra"}
        kwargs = {key: value for key, value in entry.items() if key in known}
        extra = {key: value for key, value in entry.items() if key not in known}
        if "data_folder" not in kwargs:
            raise ValueError(f"dataset {name!r}: missing required key data_folder")
        return cls(name=name, extra=extra, **kwargs)


def datasets_from_training_config(config: Mapping[str, Any]) -> list[DatasetConfig]:
    """All entries of the `datasets:` mapping of a reference training YAML, in file order."""
    datasets = config.get("datasets")
    if not isinstance(datasets, Mapping) or not datasets:
        validation.fail("training config", "datasets", datasets, "a non-empty mapping of dataset name -> keys")
    return [DatasetConfig.from_mapping(str(name), entry) for name, entry in datasets.items()]
