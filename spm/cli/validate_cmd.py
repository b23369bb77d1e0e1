"""``spm validate WORKFLOW [--json] [-q]``: the dry-run check, without a robot."""

from __future__ import annotations

import argparse

from spm.cli.common import counted, print_json, report_workflow_error
from spm.diagnostics import WorkflowError
from spm.plan.validate import validate_file


def add_parser(sub) -> None:
    p = sub.add_parser("validate", help="check a workflow (schema, plugins, params, plans against arm limits) without moving anything")
    p.add_argument("workflow", help="workflow YAML file")
    p.add_argument("--backend", help="validate for this backend instead of setup.backend")
    p.add_argument("--json", action="store_true", help='print {"valid": bool, "errors": [...]}')
    p.add_argument("-q", "--quiet", action="store_true", help="print only the one-line verdict, not the tree (errors as always, on stderr)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        wf = validate_file(args.workflow, backend=args.backend)
    except WorkflowError as exc:
        return report_workflow_error(exc, args.json)
    if args.json:
        print_json({"valid": True, "errors": [], "procedure": wf.procedure.id, "phases": len(wf.phases), "subtasks": sum(1 for _ in wf.subtasks())})
    else:
        if not args.quiet:
            print(wf.tree())
        print(f"valid: {counted(len(wf.phases), 'phase')}, {counted(sum(1 for _ in wf.subtasks()), 'subtask')}")
    return 0
