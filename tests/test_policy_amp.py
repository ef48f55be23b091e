"""``--policy.use_amp=true``: bfloat16 inference on CPU, float32 paths close to fp32, training still works."""

from __future__ import annotations

import torch
from limo_policy_helpers import random_batch, tiny_config

from lerobot_limo.modeling_limo import LimoPolicy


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
