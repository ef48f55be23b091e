"""Methods under evaluation: a LiMo checkpoint, the paper's baselines, or any callable (paper IV-C).

A method maps a `FrameBatch` of F frames with G goal slots to paths ``(F, G, 50, 3)`` [x, y, yaw] in the
robot frame, one per slot (values on slots it is not scored on are ignored). Built-ins:

- ``policy``: a LiMo checkpoint (`policy_method`); all goals of a frame are decoded against one encoding
  of its image (multi-goal inference, docs/DESIGN.md section 2);
- ``straight_line``: straight to the goal, capped at 5 m, 50 evenly spaced waypoints facing the goal;
- ``recorded``: the dataset's teleop path (the real-world path), scored on teleop goals only, so it appears
  in the D_TEL column only, as in the paper's table II;
- ``planner``: the geometric planner run on the ground-truth map (an oracle), also used to filter goals;
- ``labels``: the dataset's path of every slot (recorded for teleop, planner label for geometric goals).

Any callable ``fn(batch: FrameBatch) -> Tensor (F, G, 50, 3)`` plugs in, wrapped in `Method` for a name.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from lerobot_limo import dataset_schema as schema
from lerobot_limo.evaluation.dataset import FrameBatch
from lerobot_limo.runtime.checkpoints import CheckpointError, resolve_checkpoint
from lerobot_limo.se2 import straight_line_path

PathFn = Callable[[FrameBatch], torch.Tensor]
BUILTIN_METHODS = ("policy", "straight_line", "recorded", "planner", "labels")
DEFAULT_METHODS = ("policy", "straight_line", "recorded", "planner")


class UnknownMethodError(ValueError):
    """A method name that is not a built-in."""


@dataclass
class Method:
    """A named path predictor.

    Args:
        name: the key in results (results.json, plots); e.g. "policy" or "my_policy".
        predict: ``fn(batch) -> (F, G, 50, 3)`` paths.
        label: display name in tables and plots (default: ``name``).
        goal_sources: the slot sources it is scored on (None: all); a goal set that holds other sources
            leaves the method out (``recorded`` has only teleop paths, so no D_AUG entry).
    """

    name: str
    predict: PathFn
    label: str | None = None
    goal_sources: tuple[int, ...] | None = None

    def __post_init__(self):
        if not callable(self.predict):
            raise TypeError(
                f"method {self.name!r}: predict must be callable, got {type(self.predict).__name__}"
            )
        self.label = self.label or self.name

    def __call__(self, batch: FrameBatch) -> torch.Tensor:
        return self.predict(batch)


def straight_line_paths(
    goals: torch.Tensor, num_waypoints: int = schema.NUM_WAYPOINTS, max_length_m: float = 5.0
) -> torch.Tensor:
    """Straight paths ``(..., N, 3)`` from the robot towards ``goals (..., 3)`` (`se2.straight_line_path`)."""
    return straight_line_path(goals, num_waypoints, max_length_m)


def straight_line_method(max_length_m: float = 5.0) -> Method:
    return Method(
        "straight_line",
        lambda batch: straight_line_paths(torch.nan_to_num(batch.goals), max_length_m=max_length_m),
        label=f"straight line (<= {max_length_m:g} m)",
    )


def recorded_method() -> Method:
    return Method(
        "recorded", lambda batch: batch.labels, label="recorded paths", goal_sources=(schema.SOURCE_TELEOP,)
    )


def labels_method() -> Method:
    return Method("labels", lambda batch: batch.labels, label="dataset labels (recorded / planner)")


def planner_method() -> Method:
    return Method("planner", lambda batch: batch.oracle_paths, label="geometric planner (oracle map)")


class PolicyPredictor:
    """Paths of a LeRobot policy with its processors for every goal slot of a batch of frames.

    The goal set of each frame goes through the policy in one call: LiMo encodes the image once and decodes
    all G goals against it. Empty slots get goal (0, 0, 0); their paths are never scored.
    """

    def __init__(self, policy: torch.nn.Module, preprocessor: Callable, postprocessor: Callable):
        self.policy = policy.eval()
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self.image_keys = list(getattr(getattr(policy, "config", None), "image_keys", None) or [])

    @torch.no_grad()
    def __call__(self, batch: FrameBatch) -> torch.Tensor:
        keys = self.image_keys or list(batch.images)
        missing = [k for k in keys if k not in batch.images]
        if missing:
            raise ValueError(f"the policy needs cameras {missing}; the dataset has {sorted(batch.images)}")
        obs = {k: batch.images[k] for k in keys}
        obs[schema.GOAL_KEY] = torch.nan_to_num(batch.goals, nan=0.0)
        # LiMo's predict_goal_set keeps the goal axis even for one slot; other policies: select_action.
        predict = getattr(self.policy, "predict_goal_set", None) or self.policy.select_action
        paths = self.postprocessor(predict(self.preprocessor(obs)))
        return paths.float().cpu().reshape(*batch.goals.shape[:2], -1, 3)


def load_policy(path: str, device: str = "cpu"):
    """A LiMo checkpoint (local pretrained_model folder or hub repo id) with its pre/post-processors.

    Raises `CheckpointError` with one line naming the path and the reason.
    """
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_limo.modeling_limo import LimoPolicy

    path = resolve_checkpoint(path)  # another policy type: "not a LiMo checkpoint (type: act)"
    try:
        policy = LimoPolicy.from_pretrained(str(path))
        policy.config.device = device
        policy.to(device)
        pre, post = make_pre_post_processors(
            policy.config,
            pretrained_path=str(path),
            preprocessor_overrides={"device_processor": {"device": device}},
        )
    except Exception as err:  # any failure to load is the same user error: name the path and why
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"--policy.path={path}: not a loadable LiMo checkpoint ({reason})") from err
    return policy, pre, post


def policy_method(path: str, device: str = "cpu", name: str = "policy", label: str | None = None) -> Method:
    """The ``policy`` method for a checkpoint at ``path`` (see `load_policy`)."""
    policy, pre, post = load_policy(path, device)
    return Method(name, PolicyPredictor(policy, pre, post), label=label or "LiMo policy")


def resolve_methods(
    methods: Sequence[str | Method | Callable],
    policy_path: str | None = None,
    device: str = "cpu",
    straight_line_max_m: float = 5.0,
) -> list[Method]:
    """Method objects for names among `BUILTIN_METHODS`, `Method` objects or plain callables.

    Raises `UnknownMethodError` for an unknown name, ``ValueError`` for ``policy`` without a path or a name
    given twice, `CheckpointError` for a checkpoint that does not load.
    """
    out: list[Method] = []
    for m in methods:
        if isinstance(m, Method):
            out.append(m)
        elif isinstance(m, str):
            name = m.strip()
            if name == "policy":
                if not policy_path:
                    raise ValueError(
                        "method 'policy' needs a checkpoint: pass --policy.path=FOLDER_OR_REPO_ID"
                    )
                out.append(policy_method(policy_path, device))
            elif name == "straight_line":
                out.append(straight_line_method(straight_line_max_m))
            elif name == "recorded":
                out.append(recorded_method())
            elif name == "planner":
                out.append(planner_method())
            elif name == "labels":
                out.append(labels_method())
            else:
                raise UnknownMethodError(f"unknown method {name!r}; expected some of {list(BUILTIN_METHODS)}")
        elif callable(m):
            out.append(Method(getattr(m, "__name__", type(m).__name__), m))
        else:
            raise UnknownMethodError(f"a method must be a name, a Method or a callable, got {m!r}")
    names = [m.name for m in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"methods named more than once: {twice}")
    if not out:
        raise ValueError(f"no methods to evaluate; expected some of {list(BUILTIN_METHODS)}")
    return out


def parse_method_list(text: str | Sequence[str]) -> list[str]:
    """``"a,b"``, ``"[a, b]"`` or a list -> ``["a", "b"]``."""
    items = text.strip().strip("[]").split(",") if isinstance(text, str) else list(text)
    return [str(i).strip().strip("'\"") for i in items if str(i).strip()]
