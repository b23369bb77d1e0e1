"""Entry point of the ``spm`` console script.

The signal handlers go in before anything heavy is imported (:mod:`spm.run.interrupts`): SIGINT,
SIGTERM or SIGHUP at any moment of a command, its start-up imports included, ends it with exit 130 and one
line, never a traceback. The modules of the commands are imported inside :func:`main` for that.
"""

from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING

from spm import __version__
from spm.run import interrupts

if TYPE_CHECKING:
    import argparse  # imported in build_parser, after the signal handlers

EXIT_INTERRUPTED = 130


def builtin_commands() -> tuple:
    """The modules of the built-in commands (each has ``add_parser(sub)``)."""
    from spm.cli import calibrate_cmd, describe_cmd, disparity_cmd, plugins_cmd, replay_cmd, report_cmd, run_cmd, sweep_cmd, validate_cmd

    return (validate_cmd, plugins_cmd, describe_cmd, run_cmd, report_cmd, disparity_cmd, calibrate_cmd, sweep_cmd, replay_cmd)


def build_parser() -> argparse.ArgumentParser:
    """The built-in commands, then those that plugins register (``spm_register_commands``)."""
    import argparse

    from spm.plugins import get_registry
    from spm.plugins.registry import RegistryError

    parser = argparse.ArgumentParser(prog="spm", description="Automate surgical subtasks from surgical process models (SPM).")
    parser.add_argument("--version", action="version", version=f"spm-automation {__version__}")
    parser.add_argument("--trace-hooks", action="store_true", help="print pluggy's trace of every plugin hook call to stderr (or SPM_TRACE_HOOKS=1)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in builtin_commands():
        module.add_parser(sub)
    builtin = set(sub.choices)
    registry = get_registry()
    commands = registry.components("command")
    for name in registry.names("command"):
        command = commands[name]
        if name in builtin:
            raise RegistryError(f"plugin {registry.entries['command'][name].plugin!r} registers command {name!r}, a built-in command")
        p = sub.add_parser(name, help=command.summary, description=command.summary)
        command.add_arguments(p)
        p.set_defaults(func=command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit code. ``argv`` None: this process's command line, and the process
    ends with it (a signal after the command's end is ignored: the exit code stands); given: an
    in-process call, whose signal handlers are put back on return."""
    restore = None
    try:
        restore = interrupts.install()
        code = _command(argv)
    except KeyboardInterrupt:
        code = _interrupted()
    finally:
        if argv is None or restore is None:
            interrupts.settle()
        else:
            restore()
        # CPython remembers a KeyboardInterrupt that went through an exec() of a string (dataclasses
        # and namedtuples build their methods so, in the imports, at start-up or mid-run) and, under
        # `python -m`, ends the process by SIGINT after SystemExit instead of with our exit code,
        # although it was handled; the next exec() of a string forgets it
        exec("")  # a constant, empty string
    return code


def _interrupted() -> int:
    """Exit 130, saying which signal (later ones were ignored: the command was already stopping)."""
    print(f"spm: {interrupts.describe()}", file=sys.stderr)
    return EXIT_INTERRUPTED


def _command(argv: list[str] | None) -> int:
    import pluggy

    from spm.cli.common import UsageError
    from spm.plugins.registry import RegistryError

    try:
        if _trace_hooks_requested(sys.argv[1:] if argv is None else argv):
            from spm.plugins import request_hook_trace

            request_hook_trace()
        args = build_parser().parse_args(argv)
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
        return _interrupted()
    except Exception as exc:  # a bug must not print a traceback at a user
        if os.environ.get("SPM_DEBUG"):
            raise
        print(f"spm: internal error: {type(exc).__name__}: {exc} (set SPM_DEBUG=1 for the traceback)", file=sys.stderr)
        return 3


def _trace_hooks_requested(argv: list[str]) -> bool:
    """``--trace-hooks`` before the command: read before parsing, since the plugins (whose hook
    calls it traces) load to build the parser."""
    for token in argv:
        if token == "--trace-hooks":
            return True
        if not token.startswith("-"):
            return False
    return False


if __name__ == "__main__":
    sys.exit(main())
