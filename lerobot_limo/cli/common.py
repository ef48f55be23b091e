"""What every ``limo-*`` command shares: draccus parsing that reports a bad flag as one clear line."""

from __future__ import annotations

import sys

import draccus
import yaml
from draccus.utils import DecodingError, ParsingError


def parse_config[ConfigT](config_class: type[ConfigT], argv: list[str] | None, prog: str) -> ConfigT | None:
    """Parse ``argv`` (default: the command line) into ``config_class``.

    On a bad flag or value prints ``<prog>: error: <what is wrong>`` and returns None, so ``main`` can exit 1
    instead of showing a traceback. A value that does not decode keeps draccus' own message (it names the
    field); for a config whose ``__post_init__`` refused a value, draccus only says it "couldn't
    instantiate" the class, so the original error, which names the flag and the value, is shown instead.
    """
    args = sys.argv[1:] if argv is None else argv
    try:
        return draccus.parse(config_class, args=args)
    except (ParsingError, ValueError) as err:
        shown = err if isinstance(err, DecodingError) or err.__cause__ is None else err.__cause__
        print(f"{prog}: error: {shown}", file=sys.stderr)
        return None
    except yaml.YAMLError as err:  # draccus reads every value as YAML: an unclosed [ or { lands here
        print(f"{prog}: error: {_flag_with_bad_yaml(args)}: {_yaml_problem(err)}", file=sys.stderr)
        return None


def _yaml_problem(err: yaml.YAMLError) -> str:
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    return f"the value is not valid YAML ({problem}); check its brackets and quotes"


def _flag_with_bad_yaml(args: list[str]) -> str:
    for arg in args:
        if arg.startswith("--") and "=" in arg:
            flag, value = arg.split("=", 1)
            try:
                yaml.safe_load(value)
            except yaml.YAMLError:
                return f"{flag}={value}"
    return "a flag"


def split_group_flags(argv: list[str], group: str) -> tuple[list[str], list[str]]:
    """The ``--<group>.*`` flags of ``argv`` and the rest, in order.

    A command whose group is one of LeRobot's own config classes (``--policy.*`` as lerobot-eval takes it,
    ``--env.*`` of ``--env.type=limo_nav``) parses the rest first and that group after, so that ``--help``
    and a bad flag of its own answer without importing LeRobot and torch. ``--a.b value`` is read as
    ``--a.b=value``.
    """
    prefix = f"--{group}."
    mine: list[str] = []
    rest: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg.startswith(prefix):
            if "=" not in arg and i + 1 < len(argv) and not argv[i + 1].startswith("--"):
                arg = f"{arg}={argv[i + 1]}"
                i += 1
            mine.append(arg)
        else:
            rest.append(arg)
        i += 1
    return mine, rest


def parse_group[ConfigT](
    config_class: type[ConfigT], group: str, flags: list[str], prog: str, default_factory=None
) -> ConfigT | None:
    """``flags`` (all ``--<group>.*``) parsed into ``config_class`` as the field ``group`` of a one-field
    config, as LeRobot's commands nest it; None (after one error line) on a bad flag or value.

    ``default_factory``: the group's value when no flag names it (None: the group stays unset, for an
    abstract choice class such as LeRobot's ``PreTrainedConfig``, whose ``--<group>.type`` picks it)."""
    from dataclasses import field, make_dataclass

    # make_dataclass takes the type itself, not a string annotation, so draccus needs no module namespace.
    if default_factory is None:
        spec = (group, config_class | None, field(default=None))
    else:
        spec = (group, config_class, field(default_factory=default_factory))
    parsed = parse_config(make_dataclass(f"{group}_flags", [spec]), flags, prog)
    return None if parsed is None else getattr(parsed, group)
