"""``spm replay RUN_DIR``: re-run perception on the stereo pairs a run record kept."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("replay", help="re-run perception on a run record's stereo pairs, with its own or new parameters")
    p.set_defaults(func=lambda args: 0)
