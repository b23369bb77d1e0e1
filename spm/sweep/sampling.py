"""Drawing the samples of a SPEC, and naming them.

Grid factors are crossed (every combination, in SPEC order); ``samples`` samples are drawn per grid
point, so a sweep has ``samples x prod(len(grid))`` samples. Every other factor is drawn for all
of them at once from one ``numpy.random.default_rng(seed)``, factor after factor in SPEC order, so
the draw depends only on the SPEC; ``--limit N`` takes the first N of the same draw. A stratified
(Latin hypercube) draw cuts [0, 1) in n strata and uses each once per component; a stratified
normal maps the strata through the inverse normal CDF (``statistics.NormalDist``).

A sample's id is ``<index>-<8 hex>``: the index and the SHA-256 of its values and engine seed,
so a resumed sweep recognises what it did and a changed draw never matches an old result.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

SEED_HIGH = 2**31 - 1


@dataclass(frozen=True)
class Sample:
    index: int
    id: str
    values: dict[str, Any]
    """Factor name -> the value (plain JSON data: numbers, strings, lists)."""
    seed: int
    """The engine's seed (the factor ``seed`` if the SPEC varies it)."""


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def _unit(rng: np.random.Generator, n: int, stratified: bool) -> np.ndarray:
    """n numbers in [0, 1): one per stratum in random order if ``stratified``."""
    if stratified:
        return (rng.permutation(n) + rng.random(n)) / n
    return rng.random(n)


def _units(rng: np.random.Generator, n: int, shape: tuple[int, ...], stratified: bool) -> np.ndarray:
    """An (n, *shape) array of [0, 1) numbers, each component stratified on its own if asked."""
    k = int(np.prod(shape)) if shape else 1
    cols = np.column_stack([_unit(rng, n, stratified) for _ in range(k)]) if n else np.zeros((0, k))
    return cols.reshape((n, *shape))


def _round(values: np.ndarray, digits: int | None) -> np.ndarray:
    return values if digits is None else np.round(values, digits)


def draw_factor(factor, rng: np.random.Generator, n: int) -> list[Any]:
    """The n values of one non-grid factor."""
    kind = factor.kind
    shape = tuple(factor.shape or ())
    if kind == "cycle":
        return [factor.cycle[i % len(factor.cycle)] for i in range(n)]
    if kind == "choice":
        k = len(factor.choice)
        if factor.stratified:
            picks = rng.permutation(np.arange(n) % k)
        else:
            p = None if factor.weights is None else np.asarray(factor.weights, float) / sum(factor.weights)
            picks = rng.choice(k, size=n, p=p)
        return [factor.choice[int(i)] for i in picks]
    if kind == "integers":
        lo, hi = factor.integers
        return [_plain(v) for v in rng.integers(lo, hi, size=(n, *shape))]
    u = _units(rng, n, shape, factor.stratified)
    if kind == "uniform":
        lo, hi = factor.uniform
        values = lo + u * (hi - lo)
    elif kind == "log_uniform":
        lo, hi = factor.log_uniform
        values = np.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
    else:  # normal
        mean, sd = factor.normal
        inv = np.vectorize(NormalDist().inv_cdf)
        z = inv(np.clip(u, 1e-12, 1 - 1e-12)) if factor.stratified else rng.standard_normal(u.shape)
        values = mean + sd * z
    if factor.clip is not None:
        values = np.clip(values, *factor.clip)
    return [_plain(v) for v in _round(values, factor.round)]


def sample_id(index: int, values: dict[str, Any], seed: int, width: int) -> str:
    digest = hashlib.sha256(json.dumps({"values": values, "seed": seed}, sort_keys=True).encode()).hexdigest()
    return f"{index:0{width}d}-{digest[:8]}"


def draw(spec) -> list[Sample]:
    """Every sample of ``spec`` (a :class:`spm.sweep.spec.Spec`), in order."""
    m = spec.model
    grids = {name: f.grid for name, f in m.vary.items() if f.kind == "grid"}
    if getattr(spec, "runs", None):
        grids = {"run": spec.runs, **grids}  # a replay sweep: every run with every draw
    cells = list(itertools.product(*grids.values())) if grids else [()]
    n = len(cells) * m.samples
    rng = np.random.default_rng(m.seed)
    columns: dict[str, list[Any]] = {}
    if "run" in grids and "run" not in m.vary:
        columns["run"] = [cells[i // m.samples][0] for i in range(n)]
    for name, factor in m.vary.items():
        if factor.kind == "grid":
            pos = list(grids).index(name)
            columns[name] = [cells[i // m.samples][pos] for i in range(n)]
        else:
            columns[name] = draw_factor(factor, rng, n)
    seeds = columns["seed"] if "seed" in columns else [int(s) for s in rng.integers(1, SEED_HIGH, size=n)]
    width = max(4, len(str(max(n - 1, 0))))
    out = []
    for i in range(n):
        values = {name: _plain(col[i]) for name, col in columns.items()}
        seed = int(seeds[i])
        out.append(Sample(i, sample_id(i, values, seed, width), values, seed))
    return out
