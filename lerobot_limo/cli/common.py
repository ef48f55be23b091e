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
