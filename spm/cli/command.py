"""The base of command-line commands that plugins add (``spm_register_commands``)."""

from __future__ import annotations

import argparse
from typing import ClassVar


class Command:
    """Subclass, set ``name``, ``summary``; implement ``add_arguments`` and ``run``."""

    name: ClassVar[str]
    summary: ClassVar[str]

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, args: argparse.Namespace) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe(self) -> dict:
        parser = argparse.ArgumentParser(prog=f"spm {self.name}", description=self.summary)
        self.add_arguments(parser)
        return {"kind": "command", "name": self.name, "summary": self.summary, "doc": parser.format_help(), "params_schema": {"type": "object", "properties": {}}}
