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
    hook = amp.model.out_proj.register_forward_hook(lambda m, i, o: seen_dtypes.add(o.dtype))
    reduced = amp.select_action(batch)
    hook.remove()
    reference = fp32.select_action(batch)
    assert seen_dtypes == {torch.bfloat16}, "use_amp did not run the network in bfloat16"
    assert reduced.dtype == torch.float32 and reduced.shape == reference.shape == (2, 5, 50, 3)
    assert not torch.equal(reduced, reference)  # it really ran in another precision
    # bfloat16 keeps ~3 significant digits: paths of a few metres agree to a few cm.
    scale = reference.abs().max()
    assert (reduced - reference).abs().max() <= 0.02 * scale + 0.02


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
