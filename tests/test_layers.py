"""The layer rule of docs/ARCHITECTURE.md: every import of the project's own modules points down (or
sideways within a layer), and no command-line module imports another one.

The imports are read from the source (``ast``), including imports inside functions: a lazy import is a
dependency all the same.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("lerobot_limo", "converters", "lerobot_policy_limo")

# Module prefix -> layer (docs/ARCHITECTURE.md). The longest matching prefix wins; a module of the project
# that matches none fails the test, so a new module must be placed here.
LAYERS = {
    # 1 core: pure geometry, schema and file rules; imports nothing of the project above it.
    "lerobot_limo.se2": 1,
    "lerobot_limo.gridmap": 1,
    "lerobot_limo.camera": 1,
    "lerobot_limo.metrics": 1,
    "lerobot_limo.dataset_schema": 1,
    "lerobot_limo.io_utils": 1,
    "lerobot_limo.transforms": 1,
    "lerobot_limo.video_backend": 1,
    "lerobot_limo.locking": 1,
    # 2 data and worlds: mission readers, dataset writing, the simulator.
    "converters": 2,
    "lerobot_limo.sim": 2,
    # 3 planning, networks and control.
    "lerobot_limo.planning": 3,
    "lerobot_limo.nn": 3,
    "lerobot_limo.control": 3,
    # 4 the policy trio, evaluation, environments, the conversion pipeline, export and scale-out.
    "lerobot_limo.configuration_limo": 4,
    "lerobot_limo.modeling_limo": 4,
    "lerobot_limo.processor_limo": 4,
    "lerobot_limo.baselines": 4,  # the weight-free baseline policy types
    "lerobot_limo.evaluation": 4,
    "lerobot_limo.envs": 4,
    "lerobot_limo.pipeline": 4,
    "lerobot_limo.export": 4,
    "lerobot_limo.scaleout": 4,
    "lerobot_limo.runtime": 4,
    # 5 entry points: the commands, the package's registration import, LeRobot's discovery shim.
    "lerobot_limo.cli": 5,
    "lerobot_policy_limo": 5,
}
PACKAGE_ENTRY = "lerobot_limo"  # lerobot_limo/__init__.py registers the policy with LeRobot: layer 5
CLI_SHARED = {"lerobot_limo.cli", "lerobot_limo.cli.common"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(name: str) -> bool:
    base = ROOT.joinpath(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _layer(module: str) -> int | None:
    if module == PACKAGE_ENTRY:
        return 5
    best = None
    for prefix in LAYERS:
        if (module == prefix or module.startswith(prefix + ".")) and (
            best is None or len(prefix) > len(best)
        ):
            best = prefix
    return LAYERS[best] if best is not None else None


def _imports(path: Path, module: str) -> set[str]:
    """The project modules ``path`` imports (``from a import b`` counts as ``a.b`` when that is a module)."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = module.split(".")
                anchor = anchor[: len(anchor) - node.level + (1 if is_package else 0)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if _is_module(sub) else base)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def _project_modules() -> list[tuple[Path, str]]:
    return [
        (path, _module_name(path)) for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))
    ]


def test_every_module_has_a_layer():
    unplaced = [name for _, name in _project_modules() if _layer(name) is None]
    assert not unplaced, f"modules without a layer (add them to LAYERS and docs/ARCHITECTURE.md): {unplaced}"


def test_imports_only_point_down():
    upward = []
    for path, name in _project_modules():
        source_layer = _layer(name)
        if source_layer is None:
            continue
        for target in sorted(_imports(path, name)):
            target_layer = _layer(target)
            if target_layer is not None and target_layer > source_layer:
                upward.append(f"{name} (layer {source_layer}) imports {target} (layer {target_layer})")
    assert not upward, "imports from a lower layer to a higher one:\n" + "\n".join(upward)


def test_no_command_imports_another_command():
    crossing = []
    for path, name in _project_modules():
        if not name.startswith("lerobot_limo.cli.") or name in CLI_SHARED:
            continue
        for target in sorted(_imports(path, name)):
            if target.startswith("lerobot_limo.cli") and target not in CLI_SHARED and target != name:
                crossing.append(f"{name} imports {target}")
    assert not crossing, "command-line modules must call library functions, not each other:\n" + "\n".join(
        crossing
    )


@pytest.mark.parametrize(
    ("source", "target", "upward"),
    [
        ("converters.mission", "lerobot_limo.planning.mppi", True),
        ("lerobot_limo.cli.x", "lerobot_limo.se2", False),
    ],
)
def test_the_layer_table_orders_what_it_should(source, target, upward):
    assert (_layer(target) > _layer(source)) is upward
