"""``--policy.use_amp=true``: bfloat16 inference on CPU, float32 paths close to fp32, training still works;
on a CPU without native bf16 it falls back to fp32 with one warning naming the missing flags."""

from __future__ import annotations

import logging

import pytest
import torch
from limo_policy_helpers import random_batch, tiny_config

from lerobot_limo import cpu_features
from lerobot_limo.modeling_limo import LimoPolicy


@pytest.fixture(autouse=True)
def bf16_path(request, monkeypatch):
    """Most tests here exercise the bf16 path itself, so they force it whatever this CPU has."""
    if "fallback" not in request.node.name:
        monkeypatch.setenv(cpu_features.OVERRIDE_ENV, "force")
    cpu_features._warned.clear()
    yield
    cpu_features._warned.clear()


def _no_native_bf16(monkeypatch):
    """Pretend to run on the 2-core Xeon / EPYC of RESULTS: AVX-512 or AVX2, no bf16 dot products."""
    monkeypatch.delenv(cpu_features.OVERRIDE_ENV, raising=False)
    monkeypatch.setattr(cpu_features.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(cpu_features, "cpu_flags", lambda: frozenset({"avx2", "avx512f", "fma"}))


def _policy_pair(**overrides) -> tuple[LimoPolicy, LimoPolicy]:
    torch.manual_seed(0)
    fp32 = LimoPolicy(tiny_config(num_slots=5, **overrides)).eval()
    amp = LimoPolicy(tiny_config(num_slots=5, use_amp=True, **overrides)).eval()
    amp.load_state_dict(fp32.state_dict())
    return fp32, amp


def test_use_amp_runs_in_bfloat16_and_returns_float32_close_to_fp32():
    fp32, amp = _policy_pair()
    batch = random_batch(fp32.config, batch_size=2, num_slots=5)
    seen_dtypes = set()
    hook = torch.nn.modules.module.register_module_forward_hook(
        lambda m, i, o: seen_dtypes.add(o.dtype) if isinstance(m, torch.nn.Linear) else None
    )
    try:
        reduced = amp.select_action(batch)
    finally:
        hook.remove()
    reference = fp32.select_action(batch)
    assert seen_dtypes == {torch.bfloat16}, "use_amp did not run the network in bfloat16"
    assert reduced.dtype == torch.float32 and reduced.shape == reference.shape == (2, 5, 50, 3)
    assert not torch.equal(reduced, reference)  # it really ran in another precision
    # bfloat16 keeps ~3 significant digits: paths of a few metres agree to a few cm.
    scale = reference.abs().max()
    assert (reduced - reference).abs().max() <= 0.02 * scale + 0.02
    assert all(p.dtype == torch.float32 for p in amp.parameters())  # the policy's own weights stay fp32
    assert amp.state_dict().keys() == fp32.state_dict().keys()


def test_use_amp_follows_weight_changes():
    # The bf16 weights are cached between calls; new weights (load_state_dict, an optimizer step) count.
    fp32, amp = _policy_pair()
    batch = random_batch(fp32.config, batch_size=1, num_slots=2)
    before = amp.select_action(batch)
    torch.manual_seed(7)
    other = LimoPolicy(tiny_config(num_slots=5)).eval()
    amp.load_state_dict(other.state_dict())
    after = amp.select_action(batch)
    expected = other.select_action(batch)
    assert (after - expected).abs().max() < (before - expected).abs().max()
    assert (after - expected).abs().max() <= 0.02 * expected.abs().max() + 0.02
    with torch.no_grad():
        amp.model.out_proj.bias.add_(1.0)  # an in-place update, as an optimizer step makes
    shifted = amp.select_action(batch)
    assert torch.allclose(shifted - after, torch.ones_like(after), atol=0.02)


def test_without_use_amp_inference_is_fp32():
    fp32, _ = _policy_pair()
    seen_dtypes = set()
    hook = fp32.model.out_proj.register_forward_hook(lambda m, i, o: seen_dtypes.add(o.dtype))
    fp32.predict_action_chunk(random_batch(fp32.config, batch_size=1, num_slots=5))
    hook.remove()
    assert seen_dtypes == {torch.float32}


def test_use_amp_training_step_under_lerobot_autocast():
    # lerobot-train wraps forward in Accelerate's autocast (bf16 on CPU); the loss must backpropagate.
    _, amp = _policy_pair(dropout=0.0)
    amp.train()
    batch = random_batch(amp.config, batch_size=2, num_slots=5)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, logs = amp(batch)
    loss.backward()
    grads = [p.grad for p in amp.get_optim_params()]
    assert torch.isfinite(loss) and all(g is not None and torch.isfinite(g).all() for g in grads)
    assert all(p.dtype == torch.float32 for p in amp.parameters())


def _train(use_amp: bool, steps: int = 15) -> list[float]:
    torch.manual_seed(0)
    policy = LimoPolicy(tiny_config(num_slots=3, use_amp=use_amp, dropout=0.0)).train()
    batch = random_batch(policy.config, batch_size=4, num_slots=3)
    # A learnable target: the straight line from the robot to each goal.
    ramp = torch.linspace(0.0, 1.0, 50)[None, None, :, None]
    batch["action"] = ramp * batch["observation.goal"][:, :, None, :]
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    losses = []
    for _ in range(steps):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_amp):
            loss, _ = policy(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return losses


def test_bf16_training_steps_reduce_the_loss_as_fp32_does():
    # Optimizer steps under the autocast lerobot-train uses (Accelerate bf16 on CPU) must learn, and
    # follow the fp32 curve within bf16's precision.
    bf16, fp32 = _train(use_amp=True), _train(use_amp=False)
    assert all(torch.isfinite(torch.tensor(bf16)))
    assert bf16[-1] < 0.5 * bf16[0], bf16
    assert abs(bf16[-1] - fp32[-1]) <= 0.25 * fp32[-1] + 0.05, (bf16[-1], fp32[-1])


def test_fallback_to_fp32_without_native_bf16(monkeypatch, caplog):
    _no_native_bf16(monkeypatch)
    with caplog.at_level(logging.WARNING, logger=cpu_features.__name__):
        config = tiny_config(num_slots=2, use_amp=True)
        tiny_config(num_slots=2, use_amp=True)  # a second config: still one warning
    assert config.use_amp is False  # lerobot-train / lerobot-eval then run fp32
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1
    assert "amx_bf16 or avx512_bf16" in warnings[0] and "float32" in warnings[0]
    assert "LIMO_CPU_BF16=force" in warnings[0]


def test_fallback_at_inference_when_use_amp_is_set_later(monkeypatch):
    # limo-infer / the ROS node set use_amp on a loaded checkpoint: inference must still run fp32.
    _no_native_bf16(monkeypatch)
    policy = LimoPolicy(tiny_config(num_slots=2)).eval()
    policy.config.use_amp = True
    seen = set()
    hook = policy.model.out_proj.register_forward_hook(lambda m, i, o: seen.add(o.dtype))
    policy.select_action(random_batch(policy.config, batch_size=1, num_slots=2))
    hook.remove()
    assert seen == {torch.float32}
    assert policy.config.use_amp is False  # reports say what ran


def test_native_bf16_flags_keep_amp_and_arm_is_recognised(monkeypatch):
    monkeypatch.delenv(cpu_features.OVERRIDE_ENV, raising=False)
    monkeypatch.setattr(cpu_features.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(cpu_features, "cpu_flags", lambda: frozenset({"avx512f", "amx_bf16"}))
    assert tiny_config(num_slots=2, use_amp=True).use_amp is True
    # AVX-512 BF16 without AMX (an AMD EPYC): bf16 measured 1.8x faster at inference, 1.75x in training of
    # the paper's network (benchmarks/RESULTS.md), so it counts as native.
    monkeypatch.setattr(cpu_features, "cpu_flags", lambda: frozenset({"avx512f", "avx512_bf16"}))
    assert tiny_config(num_slots=2, use_amp=True).use_amp is True
    monkeypatch.setattr(cpu_features.platform, "machine", lambda: "aarch64")
    assert not cpu_features.has_native_bf16(frozenset({"asimd", "sve"}))
    assert cpu_features.has_native_bf16(frozenset({"asimd", "bf16"}))


def test_fallback_override_values(monkeypatch):
    _no_native_bf16(monkeypatch)
    monkeypatch.setenv(cpu_features.OVERRIDE_ENV, "force")
    assert cpu_features.cpu_bf16_allowed()
    monkeypatch.setenv(cpu_features.OVERRIDE_ENV, "off")
    monkeypatch.setattr(cpu_features, "cpu_flags", lambda: frozenset({"amx_bf16"}))
    assert not cpu_features.cpu_bf16_allowed()
    monkeypatch.setenv(cpu_features.OVERRIDE_ENV, "sometimes")
    with pytest.raises(ValueError, match="LIMO_CPU_BF16='sometimes' is not valid"):
        cpu_features.cpu_bf16_allowed()
