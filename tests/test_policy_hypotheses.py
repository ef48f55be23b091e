"""LimoConfig.num_path_hypotheses: several paths per goal with a score each, trained winner-takes-all; one
hypothesis keeps the paper's head and the released weights' layout."""

from __future__ import annotations

import pytest
import torch
from limo_policy_helpers import fit_on_batch, random_batch, tiny_config

from lerobot_limo.modeling_limo import LimoPolicy
from lerobot_limo.runtime.export import export_onnx


def _policy(seed: int = 0, **overrides) -> LimoPolicy:
    torch.manual_seed(seed)
    return LimoPolicy(tiny_config(**overrides))


def test_one_hypothesis_keeps_the_reference_layout():
    policy = _policy().eval()  # no dropout: two decodes give the same paths
    state = policy.state_dict()
    assert state["model.out_proj.weight"].shape == (3, policy.config.backbone_hidden_size)
    assert not any("hypothesis" in key for key in state)
    batch = random_batch(policy.config, 2, 4)
    memory = policy.model.encode(policy._stack_images(batch))
    paths, scores = policy.model.decode_hypotheses(memory, batch["observation.goal"])
    assert scores is None and paths.shape == (2, 4, 1, 50, 3)
    assert torch.equal(policy.model.decode(memory, batch["observation.goal"]), paths[:, :, 0])


def test_inference_returns_the_best_scored_hypothesis():
    policy = _policy(num_path_hypotheses=3, path_prior="straight_line").eval()
    batch = random_batch(policy.config, 2, 4)
    memory = policy.model.encode(policy._stack_images(batch))
    paths, scores = policy.model.decode_hypotheses(memory, batch["observation.goal"])
    assert paths.shape == (2, 4, 3, 50, 3) and scores.shape == (2, 4, 3)
    assert not torch.allclose(paths[:, :, 0], paths[:, :, 1])  # the heads differ from the start
    for winner in range(3):  # make one hypothesis' score the largest for every goal
        with torch.no_grad():
            policy.model.hypothesis_score.weight.zero_()
            policy.model.hypothesis_score.bias.copy_(
                torch.nn.functional.one_hot(torch.tensor(winner), 3) * 5.0
            )
        chosen = policy.predict_goal_set(batch)
        assert torch.allclose(chosen, paths[:, :, winner], atol=1e-6)


def test_training_loss_is_the_best_hypothesis_fit_plus_the_score_cross_entropy():
    relax, score_weight = 0.1, 0.5
    policy = _policy(
        num_path_hypotheses=3,
        hypothesis_relaxation=relax,
        hypothesis_score_loss_weight=score_weight,
        path_velocity_loss_weight=2.0,
    ).eval()  # no dropout: the hand computation decodes the same paths again
    batch = random_batch(policy.config, 3, 4, seed=1)
    loss, logs = policy.forward(batch)

    memory = policy.model.encode(policy._stack_images(batch))
    paths, scores = policy.model.decode_hypotheses(memory, batch["observation.goal"])
    labels = batch["action"][:, :, None]
    fit = (paths - labels).square().mean(dim=(-1, -2)) + 2.0 * (
        torch.diff(paths, dim=-2) - torch.diff(labels, dim=-2)
    ).square().mean(dim=(-1, -2))
    best = fit.argmin(dim=-1)
    expected_slots = []
    for b in range(3):
        for s in range(4):
            k = best[b, s]
            others = [fit[b, s, j] for j in range(3) if j != k]
            ce = -torch.log_softmax(scores[b, s], dim=-1)[k]
            expected_slots.append((1 - relax) * fit[b, s, k] + relax / 2 * sum(others) + score_weight * ce)
    # random_batch supervises every slot (teleop and geometric sources), so the loss is their plain mean.
    assert torch.allclose(loss, torch.stack(expected_slots).mean(), rtol=1e-5)
    assert logs["loss_hypothesis_score"] > 0
    assert 0.0 <= logs["hypothesis_pick_accuracy"] <= 1.0
    # Every hypothesis gets a gradient through the relaxation, the scores through the cross-entropy.
    loss.backward()
    grad = policy.model.out_proj.weight.grad.view(3, 3, -1)
    assert all(grad[k].abs().sum() > 0 for k in range(3))
    assert policy.model.hypothesis_score.weight.grad.abs().sum() > 0


def _train_on_two_detours(num_path_hypotheses: int, steps: int = 100, seed: int = 0) -> torch.Tensor:
    """The same image and goal, labelled half the time with a detour to the left and half to the right
    (as two planners would go around a box ahead); returns the trained policy's path."""
    torch.manual_seed(seed)
    config = tiny_config(
        num_slots=1,
        num_path_hypotheses=num_path_hypotheses,
        path_prior="straight_line",
        path_velocity_loss_weight=0.0,
    )
    policy = LimoPolicy(config)
    batch = random_batch(config, 8, 1)
    batch["observation.images.front"] = batch["observation.images.front"][:1].expand(8, -1, -1, -1).clone()
    batch["observation.goal"] = torch.tensor([4.0, 0.0, 0.0]).expand(8, 1, 3).clone()
    batch["observation.goal_source"] = torch.zeros(8, 1, dtype=torch.long)
    x = torch.linspace(0.08, 4.0, 50)
    bulge = 1.2 * torch.sin(torch.pi * x / 4.0)  # 1.2 m to the side half-way, back on the line at the goal
    side = torch.tensor([1.0, -1.0]).repeat(4)[:, None]
    path = torch.stack([x.expand(8, 50), side * bulge, torch.zeros(8, 50)], dim=-1)
    batch["action"] = path[:, None]
    fit_on_batch(policy, batch, steps)
    policy.eval()
    return policy.predict_action_chunk({k: v[:1] for k, v in batch.items()})[0]


def test_hypotheses_commit_to_one_detour_where_a_single_path_averages_them():
    single, several = _train_on_two_detours(1), _train_on_two_detours(3)
    middle = 24  # half-way along the path, where the labels are 1.2 m off the line
    assert abs(single[middle, 1]) < 0.3, single[middle]  # the mean of left and right: straight through
    assert abs(several[middle, 1]) > 0.9, several[middle]  # one of the two labels
    assert abs(several[-1, 0] - 4.0) < 0.3  # and still to the goal


def test_saved_policy_and_onnx_export_keep_the_hypotheses(tmp_path):
    policy = _policy(num_path_hypotheses=2, path_prior="straight_line").eval()
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = LimoPolicy.from_pretrained(tmp_path / "ckpt").eval()
    assert loaded.config.num_path_hypotheses == 2
    batch = random_batch(policy.config, 2, 3)
    assert torch.equal(loaded.predict_goal_set(batch), policy.predict_goal_set(batch))
    report = export_onnx(policy, tmp_path / "model.onnx", verify_goal_counts=(1, 3))
    assert report.max_abs_error_m < 1e-4


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"num_path_hypotheses": 0}, "num_path_hypotheses"),
        ({"hypothesis_score_loss_weight": -0.1}, "hypothesis_score_loss_weight"),
        ({"hypothesis_relaxation": 1.0}, "hypothesis_relaxation"),
        ({"hypothesis_score_target": "oracle"}, "hypothesis_score_target"),
    ],
)
def test_bad_hypothesis_settings_are_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**overrides)


def _box_map(batch: int) -> torch.Tensor:
    """Flat maps with a 0.6 m high box 0.8 m wide centred 2 m ahead (cells of 4 cm, robot at the centre)."""
    elevation = torch.zeros(batch, 200, 200)
    elevation[:, 145:155, 90:110] = 0.6
    return elevation


def test_collision_free_target_teaches_the_pick_to_avoid_the_box():
    """hypothesis_score_target=collision_free: the scores learn the best-fitting hypothesis among those whose
    footprint stays off the frame's obstacle cells; the paths still fit the label."""
    from lerobot_limo.obstacle_loss import PathCollisions

    policy = _policy(
        num_slots=2,
        num_path_hypotheses=3,
        path_prior="straight_line",
        hypothesis_score_target="collision_free",
    ).eval()
    batch = random_batch(policy.config, 2, 2, seed=3)
    batch["observation.goal"] = torch.tensor([[[4.0, 0.0, 0.0], [4.0, 1.5, 0.0]]]).expand(2, -1, -1).clone()
    batch["action"] = torch.zeros(2, 2, 50, 3)
    batch["action"][..., 0] = torch.linspace(0.08, 4.0, 50)  # labels straight through the box
    batch["observation.elevation"] = _box_map(2)
    with torch.no_grad():  # hypothesis 0 runs through the box, 1 and 2 pass it 1.5 and 3 m to the left
        policy.model.out_proj.weight.zero_()
        policy.model.out_proj.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 3.0, 0.0]))
    loss, logs = policy.forward(batch)

    memory = policy.model.encode(policy._stack_images(batch))
    paths, scores = policy.model.decode_hypotheses(memory, batch["observation.goal"])
    collides = PathCollisions()(paths, batch["observation.elevation"])
    assert collides.shape == (2, 2, 3)
    assert collides[:, 0, 0].all() and not collides[:, 0, 1:].any()  # the straight goal: only 0 collides
    fit = (paths - batch["action"][:, :, None]).square().mean(dim=(-1, -2))
    assert (fit[:, 0].argmin(dim=-1) == 0).all()  # ... and 0 fits the label best
    expected = (fit + 1e6 * collides).argmin(dim=-1)
    assert (expected[:, 0] == 1).all()  # so the pick learns the closest free one
    ce = torch.nn.functional.cross_entropy(scores.flatten(0, 1), expected.flatten())
    assert logs["loss_hypothesis_score"] == pytest.approx(ce.item(), rel=1e-5)
    assert logs["hypothesis_collision_share"] == pytest.approx(collides.float().mean().item())

    del batch["observation.elevation"]
    with pytest.raises(ValueError, match="hypothesis_score_target=collision_free needs the elevation maps"):
        policy.forward(batch)


def test_model_card_names_the_hypotheses_only_when_there_are_several():
    from lerobot_limo.modeling_limo import limo_model_card

    several = _policy(num_path_hypotheses=3)
    text = str(limo_model_card(several.config, several.parameter_counts()))
    assert "proposing 3 paths per\ngoal with a score each" in text
    single = _policy()
    assert "paths per" not in str(limo_model_card(single.config, single.parameter_counts()))
