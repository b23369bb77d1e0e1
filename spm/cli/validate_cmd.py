"""``spm validate WORKFLOW [--json]``: the dry-run check, without a robot."""

from __future__ import annotations

import argparse

from spm.cli.common import print_json, report_workflow_error
from spm.diagnostics import WorkflowError
from spm.validate import validate_file


def add_parser(sub) -> None:
    p = sub.add_parser("validate", help="check a workflow (schema, plugins, params, plans against arm limits) without moving anything")
    p.add_argument("workflow", help="workflow YAML file")
    p.add_argument("--backend", help="validate for this backend instead of setup.backend")
    p.add_argument("--json", action="store_true", help='print {"valid": bool, "errors": [...]}')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        wf = validate_file(args.workflow, backend=args.backend)
    except WorkflowError as exc:
        return report_workflow_error(exc, args.json)
    if args.json:
        print_json({"valid": True, "errors": [], "procedure": wf.procedure.id, "subtasks": sum(1 for _ in wf.subtasks())})
    else:
        print(wf.tree())
        n = sum(1 for _ in wf.subtasks())
        print(f"valid: {len(wf.phases)} phases, {n} subtasks")
    return 0
