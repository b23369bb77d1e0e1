"""spm-automation: automate surgical subtasks from surgical process models (SPM).

Data flows YAML -> validated model -> plan -> engine -> backend:

- :mod:`spm.yamlio` reads YAML keeping the file, line and column of every node;
- :mod:`spm.compose` resolves ``use:`` composition across files;
- :mod:`spm.models` holds the pydantic models of the workflow;
- :mod:`spm.validate` turns a file into a validated :class:`spm.validate.Workflow` or a list of
  :class:`spm.diagnostics.Diagnostic`;
- :mod:`spm.planning` checks motion plans against arm limits before anything moves;
- :mod:`spm.engine` executes a validated workflow on a backend and writes the run record.

The core knows no concrete subtask, primitive or backend: they come in as plugins
(:mod:`spm.hookspecs`, :mod:`spm.plugins`).
"""

__version__ = "0.1.0"
