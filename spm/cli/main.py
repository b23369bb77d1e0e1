"""Entry point of the ``spm`` console script."""

from __future__ import annotations

import argparse
import os
import sys

import pluggy

from spm import __version__
from spm.cli import calibrate_cmd, describe_cmd, disparity_cmd, plugins_cmd, report_cmd, run_cmd, validate_cmd
from spm.cli.common import UsageError
from spm.registry import RegistryError


BUILTIN_COMMANDS = (validate_cmd, plugins_cmd, describe_cmd, run_cmd, report_cmd, disparity_cmd, calibrate_cmd)


def build_parser() -> argparse.ArgumentParser:
    """The built-in commands, then those that plugins register (``spm_register_commands``)."""
    from spm.plugins import get_registry

    parser = argparse.ArgumentParser(prog="spm", description="Automate surgical subtasks from surgical process models (SPM).")
    parser.add_argument("--version", action="version", version=f"spm-automation {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in BUILTIN_COMMANDS:
        module.add_parser(sub)
    builtin = set(sub.choices)
    registry = get_registry()
    for name in registry.names("command"):
        command = registry.get("command", name)
        if name in builtin:
            raise RegistryError(f"plugin {registry.entries['command'][name].plugin!r} registers command {name!r}, a built-in command")
        p = sub.add_parser(name, help=command.summary, description=command.summary)
        command.add_arguments(p)
        p.set_defaults(func=command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()
    except (RegistryError, pluggy.PluginValidationError) as exc:
        print(f"spm: plugin error: {exc}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"spm: error: {exc}", file=sys.stderr)
        return 2
    except (RegistryError, pluggy.PluginValidationError) as exc:
        print(f"spm: plugin error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        print("spm: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a bug must not print a traceback at a user
        if os.environ.get("SPM_DEBUG"):
            raise
        print(f"spm: internal error: {type(exc).__name__}: {exc} (set SPM_DEBUG=1 for the traceback)", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
