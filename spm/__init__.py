"""spm-automation: automate surgical subtasks from surgical process models (SPM).

Data flows YAML -> model -> plan -> engine -> backend, one subpackage per stage:

- :mod:`spm.load`: YAML read keeping the file, line and column of every node (:mod:`spm.load.yamlio`),
  ``use:`` composition across files (:mod:`spm.load.compose`);
- :mod:`spm.model`: the pydantic models of a workflow (:mod:`spm.model.workflow`) and their errors
  as located diagnostics;
- :mod:`spm.plan`: a loaded workflow validated into a plan (:mod:`spm.plan.validate`), every motion
  checked against the arms' limits before anything moves (:mod:`spm.plan.motion`);
- :mod:`spm.run`: the engine that executes the plan on a backend (:mod:`spm.run.engine`) and the run
  record it writes (:mod:`spm.run.record`).

Beside the flow: :mod:`spm.perception` (feeding subtasks), :mod:`spm.calibration`,
:mod:`spm.report`, :mod:`spm.console`, :mod:`spm.sweep`, :mod:`spm.cli`.

The contracts a plugin implements stay at the top: :mod:`spm.hookspecs`, :mod:`spm.subtask`,
:mod:`spm.primitive`, :mod:`spm.backend` (with :mod:`spm.geometry` and :mod:`spm.diagnostics`,
which every stage shares). The core knows no concrete subtask, primitive or backend: they come in
as plugins (:mod:`spm.plugins`); the built-in ones are installed as ``spm_builtins``.
"""

__version__ = "0.1.0"
