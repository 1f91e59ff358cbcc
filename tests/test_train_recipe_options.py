"""The CPU recipe's two training options, both off by default (the reference's behaviour):

* `noise_draws: K` gives every sample K (timestep, noise) draws that share one encoder pass; the
  diffusion term is the mean of the K single-draw terms.
* `flip_prob: p` mirrors a training sample left-right with probability p: every frame and the goal
  image flipped, the lateral coordinates of the labels negated, the distance unchanged.
* `far_goal_prob: p` gives a training sample, with probability p, a goal from its own trajectory that
  lies at least `far_goal_behind` categories behind it or beyond the largest category ahead,
  labelled as a negative; `passed_goal_prob: p` one 1 .. `passed_goal_range` categories behind it,
  labelled 0 or, with `passed_goal_label: behind`, by the categories it lies behind.
* `actions_end_at_goal: true` ends the action labels at a goal of the same trajectory that lies
  within the horizon.
"""

from __future__ import annotations

import pytest
import torch

from helpers.training import tiny_config, write_tiny_dataset

from strnet.data.dataset import build_datasets
from strnet.models.policy import build_policy_from_config
from strnet.training.config import RunConfig
from strnet.training.objectives import build_objective


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("recipe"))


def test_noise_draws_average_the_single_draw_losses(dataset):
    config = RunConfig.from_mapping(tiny_config("nomad", dataset, noise_draws=3, alpha=0.25))
    single = build_objective(RunConfig.from_mapping(tiny_config("nomad", dataset, alpha=0.25)))
    objective = build_objective(config)
    torch.manual_seed(0)
    policy = build_policy_from_config(config.policy).eval()  # eval: dropout off, so the passes agree
    data = build_datasets(config.datasets, config.sampling, "train")
    batch = {k: torch.stack([data[i][k] for i in range(4)]) for k in ("obs_image", "goal_image", "actions", "distance", "action_mask")}
    draws = objective.draw(torch.Generator().manual_seed(0), 4)
    assert draws["noise"].shape == (4, 3, 8, 2) and draws["timesteps"].shape == (4, 3)
    means = {k: v.mean() for k, v in objective.weights(batch, draws).items()}
    with torch.no_grad():
        out = objective(policy, batch, draws, means)
        per_draw = [single(policy, batch, {**draws, "noise": draws["noise"][:, k], "timesteps": draws["timesteps"][:, k]}, means)
                    for k in range(3)]
    expected = torch.stack([o["diffusion_loss"] for o in per_draw]).mean()
    torch.testing.assert_close(out["diffusion_loss"], expected, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(out["dist_loss"], per_draw[0]["dist_loss"])
    torch.testing.assert_close(out["loss"], 0.25 * out["dist_loss"] + 0.75 * expected, atol=1e-6, rtol=1e-5)


def test_one_noise_draw_keeps_the_reference_draws(dataset):
    objective = build_objective(RunConfig.from_mapping(tiny_config("nomad", dataset)))
    draws = objective.draw(torch.Generator().manual_seed(0), 4)
    assert draws["noise"].shape == (4, 8, 2) and draws["timesteps"].shape == (4,)


def test_flip_mirrors_frames_and_lateral_labels(dataset):
    plain = RunConfig.from_mapping(tiny_config("vint", dataset))
    flipped = RunConfig.from_mapping(tiny_config("vint", dataset, flip_prob=1.0))
    a = build_datasets(plain.datasets, plain.sampling, "train")
    b = build_datasets(flipped.datasets, flipped.sampling, "train")
    for i in (0, 7, len(a) - 1):
        x, y = a[i], b[i]
        torch.testing.assert_close(y["obs_image"], x["obs_image"].flip(-1))
        torch.testing.assert_close(y["goal_image"], x["goal_image"].flip(-1))
        torch.testing.assert_close(y["actions"][:, [0, 2]], x["actions"][:, [0, 2]])  # x, cos(yaw)
        torch.testing.assert_close(y["actions"][:, [1, 3]], -x["actions"][:, [1, 3]])  # y, sin(yaw)
        torch.testing.assert_close(y["goal_pos"], x["goal_pos"] * torch.tensor([1.0, -1.0]))
        assert y["distance"] == x["distance"] and y["action_mask"] == x["action_mask"]
    # A test split is never flipped; a probability of 0.5 flips about half of the training samples.
    test_plain, test_flipped = build_datasets(plain.datasets, plain.sampling, "test"), build_datasets(flipped.datasets, flipped.sampling, "test")
    torch.testing.assert_close(test_flipped[0]["obs_image"], test_plain[0]["obs_image"])
    half = build_datasets(RunConfig.from_mapping(tiny_config("vint", dataset, flip_prob=0.5)).datasets,
                          RunConfig.from_mapping(tiny_config("vint", dataset, flip_prob=0.5)).sampling, "train")
    flips = sum(not torch.equal(half[i]["obs_image"], a[i]["obs_image"]) for i in range(0, len(a), 3))
    assert 0.25 < flips / len(range(0, len(a), 3)) < 0.75


def test_flip_prob_out_of_range_names_the_key(dataset):
    with pytest.raises(ValueError, match="flip_prob"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, flip_prob=1.5))
    with pytest.raises(ValueError, match="noise_draws"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, noise_draws=0))


def test_far_goals_come_from_the_own_trajectory_outside_the_trained_range(dataset):
    plain = RunConfig.from_mapping(tiny_config("nomad", dataset))
    far = RunConfig.from_mapping(tiny_config("nomad", dataset, far_goal_prob=1.0, far_goal_behind=3))
    a, b = build_datasets(plain.datasets, plain.sampling, "train"), build_datasets(far.datasets, far.sampling, "train")
    largest = b.datasets[0].max_dist_cat  # 10: the tiny config's distance range, waypoint spacing 1
    assert largest == 10
    for i in range(len(b)):
        x, y = a[i], b[i]
        torch.testing.assert_close(y["obs_image"], x["obs_image"])  # the observation and its labels stay
        torch.testing.assert_close(y["actions"], x["actions"])
        t, goal = int(y["current_index"]), int(y["goal_index"])
        # Every tiny trajectory is 40 frames and samples start at frame 1 (context 1), so each has a far
        # frame behind (t >= 3) or ahead (t + 11 < 40): every draw is far.
        assert y["goal_trajectory"] == y["trajectory"] and bool(y["goal_is_negative"])
        assert goal <= t - 3 or goal >= t + largest + 1, (t, goal)
        assert int(y["distance"]) == largest and float(y["action_mask"]) == 0.0
        assert torch.equal(y["goal_pos"], torch.zeros(2))
    # Both sides are drawn; the test split and a probability of 0 keep the reference's goals.
    offsets = [int(b[i]["goal_index"]) - int(b[i]["current_index"]) for i in range(len(b))]
    assert min(offsets) < 0 < max(offsets)
    test_plain, test_far = build_datasets(plain.datasets, plain.sampling, "test"), build_datasets(far.datasets, far.sampling, "test")
    assert [int(test_far[i]["goal_index"]) for i in range(len(test_far))] == [int(test_plain[i]["goal_index"]) for i in range(len(test_plain))]
    zero = RunConfig.from_mapping(tiny_config("nomad", dataset, far_goal_prob=0.0))
    c = build_datasets(zero.datasets, zero.sampling, "train")
    assert all(int(c[i]["goal_index"]) == int(a[i]["goal_index"]) for i in range(len(a)))
    half = RunConfig.from_mapping(tiny_config("nomad", dataset, far_goal_prob=0.3))
    d = build_datasets(half.datasets, half.sampling, "train")
    share = sum(int(d[i]["goal_index"]) != int(a[i]["goal_index"]) or d[i]["goal_trajectory"] != a[i]["goal_trajectory"] for i in range(len(a))) / len(a)
    assert 0.15 < share < 0.45


def test_passed_goals_lie_just_behind_and_are_labelled_zero(dataset):
    plain = RunConfig.from_mapping(tiny_config("nomad", dataset))
    passed = RunConfig.from_mapping(tiny_config("nomad", dataset, passed_goal_prob=1.0, passed_goal_range=4))
    a, b = build_datasets(plain.datasets, plain.sampling, "train"), build_datasets(passed.datasets, passed.sampling, "train")
    behind = set()
    for i in range(len(b)):
        x, y = a[i], b[i]
        torch.testing.assert_close(y["actions"], x["actions"])
        t, goal = int(y["current_index"]), int(y["goal_index"])
        assert y["goal_trajectory"] == y["trajectory"] and not bool(y["goal_is_negative"])
        assert 1 <= t - goal <= 4, (t, goal)  # every sample has a frame behind it (t >= 1)
        assert int(y["distance"]) == 0 and float(y["action_mask"]) == 0.0
        assert float(y["goal_pos"][0]) <= 0.0  # behind the robot (the tiny trajectories drive forward)
        behind.add(t - goal)
    assert behind == {1, 2, 3, 4}
    mixed = RunConfig.from_mapping(tiny_config("nomad", dataset, far_goal_prob=0.5, passed_goal_prob=0.5, far_goal_behind=5))
    c = build_datasets(mixed.datasets, mixed.sampling, "train")
    kinds = {("far" if bool(c[i]["goal_is_negative"]) else "passed") for i in range(len(c))}
    assert kinds == {"far", "passed"}


def test_passed_goals_labelled_behind_carry_their_distance(dataset):
    zero = RunConfig.from_mapping(tiny_config("nomad", dataset, passed_goal_prob=1.0, passed_goal_range=4))
    behind = RunConfig.from_mapping(tiny_config("nomad", dataset, passed_goal_prob=1.0, passed_goal_range=4,
                                                passed_goal_label="behind"))
    a, b = build_datasets(zero.datasets, zero.sampling, "train"), build_datasets(behind.datasets, behind.sampling, "train")
    labels = set()
    for i in range(len(b)):
        x, y = a[i], b[i]
        assert int(y["goal_index"]) == int(x["goal_index"]) and int(x["distance"]) == 0  # the same draws
        t, goal = int(y["current_index"]), int(y["goal_index"])
        assert int(y["distance"]) == t - goal and float(y["action_mask"]) == 0.0  # waypoint spacing 1
        labels.add(int(y["distance"]))
    assert labels == {1, 2, 3, 4}
    with pytest.raises(ValueError, match="passed_goal_label.*zero, behind"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, passed_goal_prob=0.2, passed_goal_label="mirror"))


def test_far_goal_keys_out_of_range_name_the_key(dataset):
    with pytest.raises(ValueError, match="far_goal_prob"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, far_goal_prob=-0.1))
    with pytest.raises(ValueError, match="far_goal_behind"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, far_goal_behind=0))
    with pytest.raises(ValueError, match="passed_goal_prob"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, far_goal_prob=0.6, passed_goal_prob=0.6))
    with pytest.raises(ValueError, match="passed_goal_range"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, passed_goal_range=0))


def test_aux_action_weight_adds_a_probe_regression_of_x0(dataset):
    """`aux_action_weight: w` adds w x the masked MSE of a training-only head's x0 from the condition."""
    base = RunConfig.from_mapping(tiny_config("nomad", dataset, alpha=0.25, noise_draws=2))
    config = RunConfig.from_mapping(tiny_config("nomad", dataset, alpha=0.25, noise_draws=2, aux_action_weight=0.5))
    plain, objective = build_objective(base), build_objective(config)
    assert plain.aux is None and objective.aux is not None
    torch.manual_seed(0)
    policy = build_policy_from_config(config.policy).eval()
    data = build_datasets(config.datasets, config.sampling, "train")
    batch = {k: torch.stack([data[i][k] for i in range(4)]) for k in ("obs_image", "goal_image", "actions", "distance", "action_mask")}
    draws = objective.draw(torch.Generator().manual_seed(0), 4)
    means = {k: v.mean() for k, v in objective.weights(batch, draws).items()}
    with torch.no_grad():
        out, reference = objective(policy, batch, draws, means), plain(policy, batch, draws, means)
        cond = policy.encode(batch["obs_image"], batch["goal_image"], draws["goal_mask"])
        from strnet.models import diffusion

        x0 = diffusion.normalize_deltas(diffusion.waypoints_to_deltas(batch["actions"][..., :2].float()), policy.action_min, policy.action_max)
        per_sample = ((objective.aux.action(cond) - x0) ** 2).mean(dim=(1, 2))
        mask = batch["action_mask"].float()
        expected = (per_sample * mask).mean() / (mask.mean() + 1e-2)
    assert torch.allclose(out["aux_loss"], expected, atol=1e-6)
    assert torch.allclose(out["loss"], reference["loss"] + 0.5 * expected, atol=1e-6)
    assert "aux_loss" not in reference


def test_aux_action_weight_is_for_diffusion_policies(dataset):
    with pytest.raises(ValueError, match="aux_action_weight=0.5 applies to diffusion policies"):
        build_objective(RunConfig.from_mapping(tiny_config("vint", dataset, aux_action_weight=0.5)))
    with pytest.raises(ValueError, match="aux_action_weight"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, aux_action_weight=-1))
    with pytest.raises(ValueError, match="aux_goal_weight=0.5 applies to diffusion policies"):
        build_objective(RunConfig.from_mapping(tiny_config("vint", dataset, aux_goal_weight=0.5)))
    with pytest.raises(ValueError, match="aux_goal_weight"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, aux_goal_weight=-1))


def test_aux_goal_weight_adds_a_probe_regression_of_the_goal_position(dataset):
    """`aux_goal_weight: w` adds w x the MSE of a training-only head's goal position (goal_pos / max_dist_cat)
    from the condition, over the samples whose goal is neither masked nor a negative."""
    base = RunConfig.from_mapping(tiny_config("strnet", dataset, alpha=0.25))
    config = RunConfig.from_mapping(tiny_config("strnet", dataset, alpha=0.25, aux_goal_weight=0.5))
    plain, objective = build_objective(base), build_objective(config)
    assert objective.aux.action is None and objective.aux.goal is not None
    torch.manual_seed(0)
    policy = build_policy_from_config(config.policy).eval()
    data = build_datasets(config.datasets, config.sampling, "train")
    keys = ("obs_image", "goal_image", "actions", "distance", "action_mask", "goal_pos", "goal_is_negative")
    batch = {k: torch.stack([data[i][k] for i in range(8)]) for k in keys}
    batch["goal_is_negative"][0] = True  # at least one negative, and one masked positive below
    draws = objective.draw(torch.Generator().manual_seed(0), 8)
    draws["goal_mask"][:] = torch.tensor([0, 1, 0, 0, 0, 0, 0, 0], dtype=torch.float32)
    weights = objective.weights(batch, draws)
    assert weights["goal"].tolist() == [0, 0, 1, 1, 1, 1, 1, 1]
    means = {k: v.mean() for k, v in weights.items()}
    with torch.no_grad():
        out, reference = objective(policy, batch, draws, means), plain(policy, batch, draws, means)
        cond = policy.encode(batch["obs_image"], batch["goal_image"], draws["goal_mask"])
        target = batch["goal_pos"] / config.sampling.max_dist_cat
        per_sample = ((objective.aux.goal(cond) - target) ** 2).mean(dim=1)
        expected = (per_sample * weights["goal"]).mean() / (weights["goal"].mean() + 1e-2)
    assert batch["goal_pos"][2:].abs().sum() > 0  # real targets, not zeros
    assert torch.allclose(out["aux_goal_loss"], expected, atol=1e-6)
    assert torch.allclose(out["loss"], reference["loss"] + 0.5 * expected, atol=1e-6)
    assert "aux_goal_loss" not in reference


def test_probes_load_the_action_probe_of_earlier_run_states(dataset):
    """Run states written before the goal probe hold the action probe's tensors without a prefix."""
    from strnet.training.objectives import ActionProbe

    config = RunConfig.from_mapping(tiny_config("nomad", dataset, aux_action_weight=0.5))
    objective = build_objective(config)
    earlier = ActionProbe(config.policy.encoding_size, config.policy.len_traj_pred)
    objective.aux.load_state_dict(earlier.state_dict())
    for key, value in earlier.state_dict().items():
        assert objective.aux.action.state_dict()[key].equal(value), key


def test_actions_end_at_a_goal_within_the_horizon(dataset):
    """`actions_end_at_goal`: the same draws; a positive goal d < L waypoints ahead ends the labels (the
    goal frame's pose from waypoint d on), a goal further ahead or a negative leaves them as they were."""
    plain = RunConfig.from_mapping(tiny_config("nomad", dataset))
    ending = RunConfig.from_mapping(tiny_config("nomad", dataset, actions_end_at_goal=True))
    a, b = build_datasets(plain.datasets, plain.sampling, "train"), build_datasets(ending.datasets, ending.sampling, "train")
    horizon, changed = ending.policy.len_traj_pred, 0
    for i in range(len(b)):
        x, y = a[i], b[i]
        assert int(y["goal_index"]) == int(x["goal_index"]) and int(y["distance"]) == int(x["distance"])
        d = int(y["goal_index"]) - int(y["current_index"])  # waypoint spacing 1
        if bool(y["goal_is_negative"]) or d >= horizon:
            torch.testing.assert_close(y["actions"], x["actions"])
            continue
        torch.testing.assert_close(y["actions"][:d], x["actions"][:d])
        torch.testing.assert_close(y["actions"][d:], x["actions"][d - 1 : d].expand(horizon - d, -1))
        torch.testing.assert_close(y["actions"][d - 1], y["goal_pos"])  # the last waypoint is the goal's position
        changed += int(not torch.equal(y["actions"], x["actions"]))
    assert changed > 0
    with pytest.raises(ValueError, match="actions_end_at_goal"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, actions_end_at_goal="yes"))


def test_distill_guidance_learns_the_teachers_guided_noise(dataset):
    """`distill_guidance: G`: goal-conditioned samples regress on the frozen teacher's guided prediction
    eps_masked + G (eps_goal - eps_masked) for the same noisy actions and timesteps, goal-masked ones on
    the drawn noise; the other terms are unchanged."""
    from strnet.models import diffusion

    base = RunConfig.from_mapping(tiny_config("strnet", dataset, alpha=0.25, noise_draws=2))
    config = RunConfig.from_mapping(tiny_config("strnet", dataset, alpha=0.25, noise_draws=2, distill_guidance=2,
                                                init_weights="teacher-run"))
    plain, objective = build_objective(base), build_objective(config)
    torch.manual_seed(0)
    policy = build_policy_from_config(config.policy).eval()
    torch.manual_seed(1)
    teacher = build_policy_from_config(config.policy)
    objective.set_teacher(teacher)
    assert not teacher.training and not any(p.requires_grad for p in teacher.parameters())
    data = build_datasets(config.datasets, config.sampling, "train")
    batch = {k: torch.stack([data[i][k] for i in range(6)]) for k in ("obs_image", "goal_image", "actions", "distance", "action_mask")}
    draws = objective.draw(torch.Generator().manual_seed(0), 6)
    draws["goal_mask"][:] = torch.tensor([0, 1, 0, 0, 1, 0], dtype=torch.float32)
    means = {k: v.mean() for k, v in objective.weights(batch, draws).items()}
    with torch.no_grad():
        out, reference = objective(policy, batch, draws, means), plain(policy, batch, draws, means)
        x0 = diffusion.normalize_deltas(diffusion.waypoints_to_deltas(batch["actions"][..., :2].float()), policy.action_min, policy.action_max)
        x0 = x0.repeat_interleave(2, dim=0)
        noise, timesteps = draws["noise"].flatten(0, 1), draws["timesteps"].flatten(0, 1)
        noisy = policy.noise_scheduler.add_noise(x0, noise, timesteps)
        ones, zeros = torch.ones(6), torch.zeros(6)
        goal_cond = teacher.encode(batch["obs_image"], batch["goal_image"], zeros).repeat_interleave(2, dim=0)
        masked_cond = teacher.encode(batch["obs_image"], batch["goal_image"], ones).repeat_interleave(2, dim=0)
        guided = teacher.predict_noise(noisy, timesteps, masked_cond) + 2 * (
            teacher.predict_noise(noisy, timesteps, goal_cond) - teacher.predict_noise(noisy, timesteps, masked_cond))
        masked_rows = draws["goal_mask"].repeat_interleave(2).bool()
        target = torch.where(masked_rows[:, None, None], noise, guided)
        cond = policy.encode(batch["obs_image"], batch["goal_image"], draws["goal_mask"]).repeat_interleave(2, dim=0)
        per_sample = ((policy.predict_noise(noisy, timesteps, cond) - target) ** 2).mean(dim=(1, 2)).reshape(6, 2).mean(dim=1)
        mask = batch["action_mask"].float()
        expected = (per_sample * mask).mean() / (mask.mean() + 1e-2)
    assert (guided - noise).abs().mean() > 0.1  # the teacher's targets are not the drawn noise
    assert torch.allclose(out["diffusion_loss"], expected, atol=1e-5)
    assert not torch.allclose(out["diffusion_loss"], reference["diffusion_loss"], atol=1e-3)
    torch.testing.assert_close(out["dist_loss"], reference["dist_loss"])
    expected_loss = reference["loss"] + (1 - 0.25) * (expected - reference["diffusion_loss"])
    assert torch.allclose(out["loss"], expected_loss, atol=1e-5)

    # distill_base: noise keeps the drawn noise as the base and adds (G - 1) x the teacher's direction.
    config = RunConfig.from_mapping(tiny_config("strnet", dataset, alpha=0.25, noise_draws=2, distill_guidance=3,
                                                distill_base="noise", init_weights="teacher-run"))
    objective = build_objective(config)
    objective.set_teacher(teacher)
    with torch.no_grad():
        out = objective(policy, batch, draws, means)
        direction = teacher.predict_noise(noisy, timesteps, goal_cond) - teacher.predict_noise(noisy, timesteps, masked_cond)
        target = torch.where(masked_rows[:, None, None], noise, noise + 2 * direction)
        per_sample = ((policy.predict_noise(noisy, timesteps, cond) - target) ** 2).mean(dim=(1, 2)).reshape(6, 2).mean(dim=1)
        expected = (per_sample * mask).mean() / (mask.mean() + 1e-2)
    assert torch.allclose(out["diffusion_loss"], expected, atol=1e-5)


def test_distill_guidance_needs_a_teacher_and_a_ddpm_policy(dataset):
    with pytest.raises(ValueError, match="distill_teacher.*when distill_guidance=2"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, distill_guidance=2))
    with pytest.raises(ValueError, match="distill_guidance"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, distill_guidance=-1, distill_teacher="run"))
    with pytest.raises(ValueError, match="distill_teacher"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, distill_teacher=""))
    with pytest.raises(ValueError, match="distill_base"):
        RunConfig.from_mapping(tiny_config("nomad", dataset, distill_base="data"))
    with pytest.raises(ValueError, match="distill_guidance=2 applies to DDPM policies that mask their goal"):
        build_objective(RunConfig.from_mapping(tiny_config("vint", dataset, distill_guidance=2, distill_teacher="run")))
    config = RunConfig.from_mapping(tiny_config("nomad", dataset, distill_guidance=2, distill_teacher="run"))
    objective = build_objective(config)
    policy = build_policy_from_config(config.policy)
    data = build_datasets(config.datasets, config.sampling, "train")
    batch = {k: torch.stack([data[i][k] for i in range(2)]) for k in ("obs_image", "goal_image", "actions", "distance", "action_mask")}
    draws = objective.draw(torch.Generator().manual_seed(0), 2)
    means = {k: v.mean() for k, v in objective.weights(batch, draws).items()}
    with pytest.raises(RuntimeError, match="distill_guidance=2 needs a teacher"):
        objective(policy, batch, draws, means)
