"""The layer rule of docs/ARCHITECTURE.md: every import of the project's own modules points down (or
sideways within a layer), no command-line module imports another one, and light modules stay light.

Two views of the same rule:

- what the files say: the imports are read from the source (``ast``), including imports inside
  functions (a lazy import is a dependency all the same);
- what an import really loads: each module is imported in a fresh interpreter (a forked child of one
  probe process) and its ``sys.modules`` is read. This catches what the source cannot show, such as a
  package ``__init__`` that pulls a higher layer into every one of its submodules, and a core module that
  loads torch or LeRobot although it needs neither.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("lerobot_limo", "converters", "lerobot_policy_limo")

# Module prefix -> layer (docs/ARCHITECTURE.md). The longest matching prefix wins; a module of the project
# that matches none fails the test, so a new module must be placed here.
LAYERS = {
    # 1 core: pure geometry, schema and file rules; imports nothing of the project above it. The package
    # root (lerobot_limo/__init__.py) imports nothing at all; it is placed by exact name below (as a prefix
    # it would place every module of the package).
    "lerobot_limo.lazy_exports": 1,
    "lerobot_limo.se2": 1,
    "lerobot_limo.gridmap": 1,
    "lerobot_limo.camera": 1,
    "lerobot_limo.metrics": 1,
    "lerobot_limo.dataset_schema": 1,
    "lerobot_limo.io_utils": 1,
    "lerobot_limo.transforms": 1,
    "lerobot_limo.video_backend": 1,
    "lerobot_limo.cpu_features": 1,
    "lerobot_limo.lerobot_compat": 1,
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
    "lerobot_limo.obstacle_loss": 4,  # LimoPolicy's optional clearance term (on the planner's costs)
    "lerobot_limo.small_network": 4,  # the small-network preset of the demo, benchmarks and tests
    "lerobot_limo.baselines": 4,  # the weight-free baseline policy types
    "lerobot_limo.evaluation": 4,
    "lerobot_limo.envs": 4,
    "lerobot_limo.pipeline": 4,
    "lerobot_limo.export": 4,
    "lerobot_limo.scaleout": 4,
    "lerobot_limo.runtime": 4,
    "lerobot_limo.ros": 4,  # the ROS 1 nodes (limo-ros, limo-sim-ros); the only modules importing ROS
    # 5 entry points: the commands and LeRobot's discovery module (the one place that registers with LeRobot).
    "lerobot_limo.cli": 5,
    "lerobot_policy_limo": 5,
}
PACKAGE_ROOT = "lerobot_limo"  # imports nothing: layer 1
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
    if module == PACKAGE_ROOT:
        return 1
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


# --------------------------------------------------------------------------------------------------------
# What an import really loads
# --------------------------------------------------------------------------------------------------------

# Third-party packages too heavy for a module that does not need them (seconds and hundreds of MB each).
HEAVY = ("torch", "lerobot", "transformers")

# Modules whose import must load none of HEAVY (nor planning): the core, the control layer, the mission
# readers and the simulator's world, and every package __init__ (a package's __init__ runs before any of
# its submodules, so a heavy one would make all of them heavy).
LIGHT_MODULES = (
    "lerobot_limo",
    "lerobot_limo.se2",
    "lerobot_limo.transforms",
    "lerobot_limo.gridmap",
    "lerobot_limo.camera",
    "lerobot_limo.dataset_schema",
    "lerobot_limo.io_utils",
    "lerobot_limo.video_backend",
    "lerobot_limo.cpu_features",
    "lerobot_limo.lerobot_compat",
    "lerobot_limo.control.follower",
    "converters.mission",
    "converters.teleop",
    "converters.ros_types",
    "converters.grandtour_bags",
    "converters.grandtour_zarr",
    "converters.generic_bags",
    "converters.topic_config",
    "converters.bag_files",
    "converters.bag_poses",
    "lerobot_limo.sim.world",
    "lerobot_limo.sim.robot",
    "lerobot_limo.envs.recorder",  # loaded by lerobot-eval's exit hook and by scripts reading the records
    "lerobot_limo.planning.config",
    "lerobot_limo.scaleout.config",
)
# Every command: parsing its flags (and --help) must not wait for torch or LeRobot; they are imported where
# the command runs (benchmarks/cli_help.py measures the start-up).
COMMANDS = tuple(name for _, name in _project_modules() if name.startswith("lerobot_limo.cli."))
PACKAGES_INIT = tuple(
    name for path, name in _project_modules() if path.name == "__init__.py" and name != "lerobot_policy_limo"
)
# Light third-party packages the light modules may use, imported once before the probe forks.
LIGHT_PRELOAD = (
    "numpy",
    "cv2",
    "scipy.ndimage",
    "scipy.spatial.transform",
    "yaml",
    "rosbags.highlevel",
    "draccus",
)
# A module known to need torch: the probe must see that (so the light check can fail).
HEAVY_CONTROL = "lerobot_limo.metrics"

# One probe process; each module is imported in a forked child, so every import starts from the same
# state and the interpreter start is paid once. It runs in stages: a stage first imports its ``preload``
# (third-party packages only; children then pay only for the project's own modules), then probes its
# modules. The first stage preloads light packages only, so a child that loads torch is seen doing so.
_PROBE = textwrap.dedent(
    """
    import importlib, json, os, sys
    stages = json.loads(sys.argv[1])
    results, preloaded = {}, []
    for preload, modules in stages:
        for name in preload:
            try:
                importlib.import_module(name)
            except Exception:
                pass
        before = set(sys.modules)
        preloaded.append(sorted({n.split(".")[0] for n in before}))
        for module in modules:
            read_end, write_end = os.pipe()
            pid = os.fork()
            if pid == 0:
                os.close(read_end)
                try:
                    importlib.import_module(module)
                    report = {"loaded": sorted(set(sys.modules) - before)}
                except BaseException as err:
                    report = {"error": f"{type(err).__name__}: {err}"}
                with os.fdopen(write_end, "w") as out:
                    json.dump(report, out)
                os._exit(0)
            os.close(write_end)
            with os.fdopen(read_end) as answer:
                results[module] = json.load(answer)
            os.waitpid(pid, 0)
    print(json.dumps({"results": results, "preloaded": preloaded}))
    """
)


def _probe(stages) -> tuple[dict[str, list[str]], list[list[str]]]:
    """``(module -> the modules its import adds to sys.modules, top-level packages preloaded per stage)``."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps([[list(p), list(m)] for p, m in stages])],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    answer = json.loads(done.stdout.strip().splitlines()[-1])
    errors = {m: r["error"] for m, r in answer["results"].items() if "error" in r}
    assert not errors, f"modules that fail to import: {errors}"
    return {m: r["loaded"] for m, r in answer["results"].items()}, answer["preloaded"]


def _third_party_imports(modules) -> list[str]:
    """Every non-project import of ``modules`` (module level or in functions), for preloading."""
    names = set()
    for path, name in _project_modules():
        if name not in modules:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names.add(node.module)
    return sorted(n for n in names if n.split(".")[0] not in (*PACKAGES, "__future__"))


@pytest.fixture(scope="module")
def probed():
    if not hasattr(os, "fork"):
        pytest.skip("the import probe forks (POSIX only)")
    light = (*LIGHT_MODULES, *PACKAGES_INIT, *COMMANDS, HEAVY_CONTROL)
    # The rest of layers 1 to 3 (planning, networks, dataset writing, the simulator), where a heavy import
    # is legitimate. Layers 4 and 5 are left to the source check: above them is only the command layer,
    # and a real import of theirs costs the whole of LeRobot's training and eval stacks.
    rest = [name for _, name in _project_modules() if name not in light and _layer(name) <= 3]
    return _probe([(LIGHT_PRELOAD, light), (_third_party_imports(rest), rest)])


def test_light_modules_load_neither_torch_nor_lerobot_nor_planning(probed):
    loaded, preloaded = probed
    assert not set(preloaded[0]) & set(HEAVY), "the light stage's preload already holds a heavy package"
    heavy = {}
    for module in (*LIGHT_MODULES, *PACKAGES_INIT):
        names = loaded[module]
        found = sorted({n.split(".")[0] for n in names} & set(HEAVY))
        if not module.startswith("lerobot_limo.planning"):
            found += [n for n in names if n == "lerobot_limo.planning"]
        if found:
            heavy[module] = found
    assert not heavy, f"imports that load heavy packages they do not need: {heavy}"
    assert "torch" in loaded[HEAVY_CONTROL]  # the probe sees a heavy import where there is one


def test_commands_parse_without_torch_or_lerobot(probed):
    loaded, _ = probed
    heavy = {}
    for module in COMMANDS:
        found = sorted({n.split(".")[0] for n in loaded[module]} & set(HEAVY))
        if found:
            heavy[module] = found
    assert not heavy, f"commands that load heavy packages before parsing their flags: {heavy}"


def test_what_each_import_loads_points_down(probed):
    """Importing a module of layers 1 to 3 or a package's __init__ loads no project module of a higher
    layer."""
    loaded, _ = probed
    upward = []
    for module, names in loaded.items():
        source_layer = _layer(module)
        for name in names:
            target_layer = _layer(name) if name.split(".")[0] in PACKAGES else None
            if target_layer is not None and source_layer is not None and target_layer > source_layer:
                upward.append(
                    f"importing {module} (layer {source_layer}) loads {name} (layer {target_layer})"
                )
    assert not upward, "imports that load a higher layer:\n" + "\n".join(upward)
