"""Package-level names that import their module on first use (PEP 562), so importing a package is cheap.

A package such as `lerobot_limo.planning` offers its public API at the top (``from lerobot_limo.planning
import plan_paths``) without importing torch when only ``lerobot_limo.planning.config`` is wanted: Python
runs a package's ``__init__`` before any of its submodules, so an ``__init__`` that imported everything
would make every submodule as heavy as the heaviest one.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(
    package: str, exports: dict[str, tuple[str, ...]]
) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package`` whose public names live in its submodules.

    ``exports`` maps a submodule's name (relative to ``package``) to the names it provides, e.g.
    ``{"mppi": ("plan_paths", "PlanResult")}``. A name's module is imported when the name is first read.
    """
    module_of = {name: f"{package}.{module}" for module, names in exports.items() for name in names}

    def __getattr__(name: str) -> object:
        if name not in module_of:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module_of[name]), name)
        vars(importlib.import_module(package))[name] = value  # later reads skip this function
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(importlib.import_module(package)), *module_of})

    return __getattr__, __dir__, sorted(module_of)
