"""The SPEC of a sweep (``spm sweep SPEC.yaml``), read with a mark on every node so that every
problem names the file, line, column and field.

```yaml
sweep: 1
workflow: ../../workflows/cholecystectomy.yaml   # relative to this file
backend: dry-run                                 # optional: overrides setup.backend
seed: 2017                                       # the draw's seed
samples: 36                                      # per grid point (all grids crossed)
set:                                             # the same in every sample
  setup.record.images: none
vary:                                            # one column per name
  texture: {path: setup.scene.phantom.texture, cycle: [tissue, kraft]}
  rotation_deg: {path: setup.scene.phantom.rotation_deg, uniform: [0, 60], stratified: true, round: 1}
  click_noise_px: {uniform: [-3, 3], shape: [2, 2]}           # no path: only for derive
derive:                                          # registered functions; $name: a sampled value
  - {fn: shift, with: {paths: [setup.scene.arms.psm1.position_mm.2], value: $distance_mm, reference: 350}}
measure:                                         # registered functions reading the finished run
  - {fn: phantom_truth, with: {arm: psm1}}
report: {error: line_mm, error_goal: 2.0, against: [rotation_deg, distance_mm]}
```
"""

from __future__ import annotations

import copy
import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from annotated_types import Len
from pydantic import Field, model_validator

from spm.diagnostics import Diagnostic, Mark, WorkflowError, format_loc
from spm.model.schema_errors import validate_model
from spm.model.workflow import StrictModel

KINDS = ("grid", "choice", "cycle", "uniform", "log_uniform", "normal", "integers")
"""What a factor's values are: every one of a list (crossed with the other grids), drawn from a
list, a list in turn, or a distribution."""
COLUMN = re.compile(r"^[a-z][a-z0-9_]*$")
RESERVED = frozenset(
    (
        "sample_id", "index", "seed", "status", "reason", "exit_code", "success", "iterations", "sim_s", "validate_s",
        "run_s", "wall_s", "cpu_s", "attempts", "worker", "run_dir", "report", "error", "finished_at", "failed_subtask",
    )
)
"""Columns every sample has; a factor or a measure may not use these names (``seed`` may be a
factor: it is then the engine's seed)."""

Pair = Annotated[list[float], Len(2, 2)]


class Factor(StrictModel):
    """One varied quantity: exactly one of ``grid``, ``choice``, ``cycle``, ``uniform``,
    ``log_uniform``, ``normal``, ``integers``."""

    path: str | list[str] | None = None
    """Where the value goes in the workflow (several paths: the same value at each); none: a value
    only derive functions use (``$name``)."""
    grid: list[Any] | None = None
    """Every value, crossed with the other grids (``samples`` samples per grid point)."""
    choice: list[Any] | None = None
    """Drawn from the list (``weights``: their probabilities; ``stratified``: each equally often)."""
    weights: list[float] | None = None
    cycle: list[Any] | None = None
    """The values in turn: sample i takes item i mod len."""
    uniform: Pair | None = None
    """[low, high)."""
    log_uniform: Pair | None = None
    """[low, high), both > 0: uniform in the logarithm."""
    normal: Pair | None = None
    """[mean, standard deviation]."""
    integers: Annotated[list[int], Len(2, 2)] | None = None
    """[low, high): whole numbers."""
    stratified: bool = False
    """Latin hypercube for uniform, log-uniform and normal (every 1/n-th of the range used once per
    component), balanced for choice."""
    shape: list[Annotated[int, Field(ge=1)]] | None = None
    """An array of independent draws per sample (e.g. [2, 2]: x, y noise of two points)."""
    round: int | None = Field(default=None, ge=0, le=12)
    """Decimals kept."""
    clip: Pair | None = None
    """[low, high] a drawn number is clipped to (normal)."""

    @model_validator(mode="after")
    def _one_kind(self) -> Factor:
        given = [k for k in KINDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of {', '.join(KINDS)}" + (f" (got {', '.join(given)})" if given else ""))
        kind = given[0]
        values = getattr(self, kind)
        if kind in ("grid", "choice", "cycle") and not values:
            raise ValueError(f"{kind}: needs at least one value")
        if self.weights is not None:
            if kind != "choice" or len(self.weights) != len(self.choice or []):
                raise ValueError("weights: one per choice value, and only with choice")
            if any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
                raise ValueError("weights: non-negative, not all zero")
        if kind in ("uniform", "log_uniform", "integers") and not values[0] < values[1]:
            raise ValueError(f"{kind}: low {values[0]} must be below high {values[1]}")
        if kind == "log_uniform" and values[0] <= 0:
            raise ValueError("log_uniform: both ends must be > 0")
        if kind == "normal" and values[1] < 0:
            raise ValueError("normal: the standard deviation must be >= 0")
        if self.stratified and kind in ("grid", "cycle", "integers"):
            raise ValueError(f"stratified: not for {kind} (it applies to uniform, log_uniform, normal and choice)")
        if self.shape is not None and kind in ("grid", "cycle", "choice"):
            raise ValueError(f"shape: only for distributions, not {kind}")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in KINDS if getattr(self, k) is not None)

    @property
    def paths(self) -> list[str]:
        return [] if self.path is None else [self.path] if isinstance(self.path, str) else list(self.path)


class Call(StrictModel):
    """A registered sweep function and its ``with:`` arguments (``$name``: a sampled value)."""

    fn: str
    with_: dict[str, Any] = Field(default_factory=dict, alias="with")


class ReportSpec(StrictModel):
    """What ``sweep.html`` draws."""

    factors: list[str] | None = None
    """Success rate per value (or per range) of these factors (default: every factor)."""
    error: str | None = None
    """A measured column (a number, or a list of numbers per sample, e.g. each dissection's
    distance from the line): its distribution, against ``against``, and the worst samples."""
    error_goal: float | None = None
    """Drawn as a line on the error plots (same unit as ``error``)."""
    against: list[str] | None = None
    """Numeric factors to plot the error against (default: every numeric factor)."""
    worst: int = Field(default=10, ge=0)
    """How many worst samples are listed (by error; failures first)."""


class SweepSpec(StrictModel):
    """The top level of a SPEC."""

    sweep: Literal[1]
    workflow: str | None = None
    """The base workflow (relative to the SPEC); or ``replay``."""
    replay: str | list[str] | None = None
    """Instead of a workflow: run record folders (globs relative to the SPEC, e.g.
    ``../runs/sweep-calot/runs/*``) whose kept stereo pairs are replayed (``spm replay``) with the
    varied perception params: every run with every draw; ``vary``/``set`` paths are then dotted
    into the subtask's ``perception`` params (``profile.target_in_group``)."""
    backend: str | None = None
    seed: int = 0
    samples: int = Field(default=1, ge=1)
    cpus_per_sample: float = Field(default=1.0, gt=0)
    """CPUs a sample asks of a Ray cluster (the process pool runs one sample per worker)."""
    set: dict[str, Any] = Field(default_factory=dict)
    vary: dict[str, Factor] = Field(default_factory=dict)
    derive: list[Call] = Field(default_factory=list)
    measure: list[Call] = Field(default_factory=list)
    report: ReportSpec = Field(default_factory=ReportSpec)

    @model_validator(mode="after")
    def _workflow_or_replay(self) -> SweepSpec:
        if (self.workflow is None) == (self.replay is None):
            raise ValueError("give either workflow (a workflow to run) or replay (run records to replay)")
        if self.replay is not None and (self.derive or self.measure or self.backend):
            raise ValueError("a replay sweep takes no derive, measure or backend: it re-runs perception only")
        return self

    @property
    def replay_globs(self) -> list[str]:
        return [] if self.replay is None else [self.replay] if isinstance(self.replay, str) else list(self.replay)


class SpecError(WorkflowError):
    """A SPEC that cannot be used; carries every problem found, each at its file and line."""


@dataclass
class Spec:
    """A checked SPEC: the model, its file, the base workflow (plain data) and its text's hash."""

    model: SweepSpec
    path: Path
    node: Any
    workflow_path: Path
    base_doc: dict
    workflow_sha: str
    runs: list[str] | None = None
    """A replay sweep's run record folders (absolute), in order."""

    def mark(self, *loc: str | int) -> Mark:
        from spm.load.yamlio import locate

        return locate(self.node, tuple(loc))

    def error(self, loc: tuple, message: str) -> Diagnostic:
        return Diagnostic.at(self.mark(*loc), format_loc(loc), message)

    @property
    def key(self) -> str:
        """Names the sweep: the SPEC's content (all but ``report``) and the base workflow's text.
        A folder holding results of another key is not resumed with this SPEC."""
        content = self.model.model_dump(mode="json", by_alias=True, exclude={"report"})
        blob = json.dumps({"spec": content, "workflow_sha": self.workflow_sha}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_spec(path: str | Path, samples: int | None = None) -> Spec:
    """Read and check ``path`` (``samples`` overrides the SPEC's); raises :class:`SpecError`."""
    from spm.load.yamlio import read_yaml_file

    path = Path(path)
    node, errors = read_yaml_file(path, str(path))
    if node is None or errors:
        raise SpecError(errors)
    if not isinstance(node, dict):
        raise SpecError([Diagnostic.at(getattr(node, "mark", Mark(str(path), 1, 1)), "", "a SPEC is a mapping with sweep: 1, workflow, vary, ...")])
    model = validate_model(SweepSpec, node, (), errors)
    if model is None:
        raise SpecError(errors)
    model = SweepSpec.model_validate(json.loads(json.dumps(node)))  # plain lists and dicts inside (the marked ones do not pickle or dump)
    if samples is not None:
        model = model.model_copy(update={"samples": samples})
    if model.replay is not None:
        return _replay_spec(path, node, model)
    assert model.workflow is not None  # SweepSpec._workflow_or_replay: one of the two is given
    wf_path = (path.parent / model.workflow).resolve()
    spec = Spec(model, path, node, wf_path, {}, "")
    if not wf_path.is_file():
        raise SpecError([spec.error(("workflow",), f"no such file: {model.workflow} (looked for {wf_path})")])
    import yaml

    text = wf_path.read_text(encoding="utf-8")
    try:
        base = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SpecError([spec.error(("workflow",), f"{model.workflow} is not YAML: {exc}")]) from None
    if not isinstance(base, dict):
        raise SpecError([spec.error(("workflow",), f"{model.workflow} is not a workflow (a mapping with spm, procedure, setup)")])
    spec.base_doc = json.loads(json.dumps(base, default=str))
    spec.workflow_sha = hashlib.sha256(text.encode()).hexdigest()
    problems = check_spec(spec)
    if problems:
        raise SpecError(problems)
    return spec


def _replay_spec(path: Path, node: Any, model: SweepSpec) -> Spec:
    """A replay sweep: the run folders its globs name (each with kept pairs), hashed by their events."""
    import glob

    spec = Spec(model, path, node, Path(path).resolve(), {}, "")
    runs: list[str] = []
    for i, pattern in enumerate(model.replay_globs):
        loc = ("replay",) + ((i,) if isinstance(model.replay, list) else ())
        found = sorted(p for p in glob.glob(str(path.parent / pattern)) if (Path(p) / "events.jsonl").is_file())
        if not found:
            raise SpecError([spec.error(loc, f"'{pattern}' names no run record folder (none with an events.jsonl, relative to {path.parent})")])
        runs += [str(Path(p).resolve()) for p in found if str(Path(p).resolve()) not in runs]
    digest = hashlib.sha256()
    for run in runs:
        digest.update(run.encode())
        digest.update(hashlib.sha256((Path(run) / "events.jsonl").read_bytes()).digest())
    spec.runs = runs
    spec.workflow_sha = digest.hexdigest()
    problems = []
    for name in model.vary:
        if not COLUMN.match(name) or (name in RESERVED and name != "seed") or name == "run":
            problems.append(spec.error(("vary", name), f"factor name '{name}' must match {COLUMN.pattern} and not be a column every sample has (or 'run')"))
    if problems:
        raise SpecError(problems)
    return spec


def check_spec(spec: Spec) -> list[Diagnostic]:
    """What the schema cannot see: names, paths into the workflow, functions and their ``with:``."""
    from spm.plugins import get_registry
    from spm.sweep.sampling import draw
    from spm.sweep.variant import PathError, set_path

    m = spec.model
    out: list[Diagnostic] = []
    for name, factor in m.vary.items():
        if not COLUMN.match(name):
            out.append(spec.error(("vary", name), f"factor name '{name}' must match {COLUMN.pattern} (it names a column)"))
        elif name in RESERVED and name != "seed":
            out.append(spec.error(("vary", name), f"factor name '{name}' is a column every sample has; choose another"))
        if name == "seed" and (factor.kind not in ("grid", "cycle", "choice", "integers") or factor.paths):
            out.append(spec.error(("vary", name), "the factor 'seed' is the engine's seed: whole numbers (grid, cycle, choice or integers), no path"))
    functions = get_registry().components("sweep_function")
    for section, role in (("derive", "derive"), ("measure", "measure")):
        for i, call in enumerate(getattr(m, section)):
            fn = functions.get(call.fn)
            names = [n for n, f in functions.items() if f.role == role]
            if fn is None or fn.role != role:
                from spm.diagnostics import did_you_mean

                what = f"'{call.fn}' is a {fn.role} function, not a {role} one" if fn is not None else f"unknown {role} function '{call.fn}'{did_you_mean(call.fn, names)}"
                out.append(spec.error((section, i, "fn"), what))
    for name in m.report.factors or []:
        if name not in m.vary:
            out.append(spec.error(("report", "factors"), f"'{name}' is not a factor of vary: ({', '.join(m.vary)})"))
    for name in m.report.against or []:
        if name not in m.vary:
            out.append(spec.error(("report", "against"), f"'{name}' is not a factor of vary: ({', '.join(m.vary)})"))
    if out:
        return out
    # the first sample's variant: every path, $name and with: is tried before anything runs
    first = draw(spec)[0]
    doc = copy.deepcopy(spec.base_doc)
    for dotted, value in m.set.items():
        try:
            set_path(doc, dotted, value)
        except PathError as exc:
            out.append(spec.error(("set", dotted), str(exc)))
    for name, factor in m.vary.items():
        for j, dotted in enumerate(factor.paths):
            try:
                set_path(doc, dotted, first.values[name])
            except PathError as exc:
                loc = ("vary", name, "path") + ((j,) if isinstance(factor.path, list) else ())
                out.append(spec.error(loc, str(exc)))
    if out:
        return out
    from spm.sweep.sample import call_params

    for section in ("derive", "measure"):
        for i, call in enumerate(getattr(m, section)):
            fn = functions[call.fn]  # each one was found above
            try:
                params = call_params(fn, call.with_, first.values)
            except KeyError as exc:
                out.append(spec.error((section, i, "with"), f"${exc.args[0]} is not a factor of vary: ({', '.join(m.vary)})"))
                continue
            except WorkflowError as exc:
                out += [Diagnostic.at(spec.mark(section, i, "with"), f"{section}[{i}].with" + (f".{d.loc}" if d.loc else ""), d.message) for d in exc.diagnostics]
                continue
            if section == "derive":
                try:
                    for dotted, value in fn.derive(doc, params).items():
                        set_path(doc, dotted, value)
                except (PathError, ValueError, TypeError) as exc:
                    out.append(spec.error((section, i), f"{call.fn}: {exc}"))
    return out
