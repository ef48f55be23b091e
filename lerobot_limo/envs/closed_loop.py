"""`rollout`: the closed loop of lerobot-eval as a Python call (limo-eval, benchmarks, notebooks)."""

from __future__ import annotations

from pathlib import Path

from lerobot_limo.envs.configuration import LimoNavConfig
from lerobot_limo.envs.recorder import EVAL_INFO_KEY, make_vector_env, summarize


def rollout(
    policy,
    env_config: LimoNavConfig | None = None,
    n_episodes: int = 20,
    seed: int = 1000,
    batch_size: int = 1,
    preprocessor=None,
    postprocessor=None,
    videos_dir: str | Path | None = None,
    max_episodes_rendered: int = 0,
) -> dict:
    """Run ``policy`` closed loop for ``n_episodes`` episodes of `limo_nav` (episode i uses seed + i).

    This is lerobot-eval's own loop (`lerobot.scripts.lerobot_eval.eval_policy`) on the same vector env,
    so results equal ``lerobot-eval --env.type=limo_nav --seed=SEED`` with the same batch size. Without
    processors, the policy's are made from its config (`make_pre_post_processors`; from its checkpoint when
    ``policy.config.pretrained_path`` is set).

    Returns ``{"lerobot": <eval_policy's info: per_episode, aggregated>, "limo_nav": {success_pct,
    collision_pct, spl_pct, ..., "per_episode": [records]}}``.
    """
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy

    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    env_config = env_config or LimoNavConfig()
    if preprocessor is None or postprocessor is None:
        pretrained = getattr(policy.config, "pretrained_path", None)
        preprocessor, postprocessor = make_pre_post_processors(
            policy.config,
            pretrained_path=str(pretrained) if pretrained else None,
            preprocessor_overrides={"device_processor": {"device": str(policy.config.device)}}
            if pretrained
            else {},
        )
    env_pre, env_post = env_config.get_env_processors()
    env = make_vector_env(env_config, min(batch_size, n_episodes), output_dir_from_command_line=False)
    try:
        info = eval_policy(
            env,
            policy,
            env_pre,
            env_post,
            preprocessor,
            postprocessor,
            n_episodes=n_episodes,
            max_episodes_rendered=max_episodes_rendered,
            videos_dir=Path(videos_dir) if videos_dir else None,
            start_seed=seed,
        )
    finally:
        env.close()
    episodes = env.episodes()[:n_episodes]
    return {"lerobot": info, EVAL_INFO_KEY: {**summarize(episodes), "per_episode": episodes}}
