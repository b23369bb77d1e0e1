"""``spm replay`` of a blunt dissection: perception re-run on the stereo pairs the record kept.

The record has, per subtask, one ``perception_setup`` event (the calibration and the perception
params as run: the stereo search range from ``depth_range_mm`` and the exposure detector from
``target_depth_mm`` / ``exposed_fraction`` already folded in, and the surgeon's line), and per
decision a ``perception`` event naming its lossless pair (``stereo_pair``) and the groups picked
before it (``recent_groups``, which the next target avoids). The exposure also reads the groove
depth of the earlier status-ok decisions (``profile.exposure_history``): the replay passes its own
replayed ones, as the subtask passed its own. With the recorded params the replay
is the same computation on the same pixels, so every decision comes out the same; with new params
(``overrides`` of the ``perception`` params, e.g. ``{"profile": {"target_in_group": "centre"}}``)
it shows where a decision changes: the status (ok or refused), the reason, the target, the
exposure.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

DECISION_FIELDS = ("status", "reason", "exposed", "exposure_fraction", "target_px", "target_group", "confidence")


def merge(base: Any, override: Any) -> Any:
    """``override`` merged into ``base`` (mappings key by key, anything else replaced)."""
    if isinstance(base, dict) and isinstance(override, dict):
        out = dict(base)
        for k, v in override.items():
            out[k] = merge(base.get(k), v) if k in base else v
        return out
    return override


def _plain(value: Any) -> Any:
    from spm.run.record import _default

    return json.loads(json.dumps(value, default=_default))


def recorded_decision(event: dict) -> dict:
    target = event.get("target") or {}
    return {
        "status": event.get("status"),
        "reason": event.get("reason"),
        "exposed": event.get("exposed"),
        "exposure_fraction": event.get("exposure_fraction"),
        "target_px": _plain(target.get("px")) if target else None,
        "target_group": target.get("group") if target else None,
        "confidence": event.get("confidence"),
    }


def replayed_decision(result) -> dict:
    """The decision of a :class:`DissectionResult`, rounded as the subtask records it."""
    target = result.target
    return {
        "status": result.status,
        "reason": result.reason,
        "exposed": _plain(result.exposed),
        "exposure_fraction": round(result.exposure_fraction, 4),
        "target_px": _plain(target["px"]) if target is not None else None,
        "target_group": _plain(target["group"]) if target is not None else None,
        "confidence": round(result.confidence, 4),
    }


class ReplayInputError(ValueError):
    """The record cannot be replayed (a missing pair or setup) or the overrides are invalid."""


def perception_params(setup: dict, overrides: dict | None):
    from pydantic import ValidationError

    from spm_builtins.subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams

    data = merge(setup["perception"], overrides or {})
    try:
        return BluntDissectionPerceptionParams.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors(include_url=False))
        raise ReplayInputError(f"the perception params with the overrides are invalid: {problems}") from None


def replay_decisions(run_dir: Path, events: list[dict], subtask: str, overrides: dict | None = None) -> list[dict]:
    """Every recorded decision of ``subtask`` against the same decision re-run (see the module doc)."""
    import cv2

    from spm.perception.calibration import StereoCalibration
    from spm_builtins.subtasks.blunt_dissection.pipeline import DissectionPipeline

    run_dir = Path(run_dir)
    setups = [e for e in events if e.get("type") == "perception_setup" and e.get("subtask") == subtask]
    if not setups:
        raise ReplayInputError(f"subtask {subtask}: the record has no perception_setup event (recorded with setup.record.images: none, or by an older spm)")
    setup = setups[-1]
    pipeline = DissectionPipeline(StereoCalibration.model_validate(setup["calibration"]), perception_params(setup, overrides))
    line = setup["line"]
    out = []
    depths: list[np.ndarray] = []
    for e in events:
        if e.get("type") != "perception" or e.get("subtask") != subtask:
            continue
        if not e.get("stereo_pair"):  # not replayable: the exposure of the next one reads what was recorded
            if e.get("status") == "ok" and e.get("groove_depth_mm") is not None:
                depths.append(np.array(e["groove_depth_mm"], float))  # None (unmeasured) becomes NaN
            continue
        images = []
        for side in ("left", "right"):
            rel = e["stereo_pair"][side]
            path = (run_dir / rel).resolve()
            if not path.is_relative_to(run_dir.resolve()) or not path.is_file():
                raise ReplayInputError(f"{run_dir / rel}: the {side} image of iteration {e.get('iteration', 0) + 1} is missing")
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ReplayInputError(f"{run_dir / rel}: not an image OpenCV can read")
            images.append(img)
        located = pipeline.locate(images[0], images[1], line["start_px"], line["end_px"], e.get("recent_groups") or [], earlier_depths_mm=depths)
        if located.result.status == "ok":
            depths.append(np.asarray(located.result.groove_depth_mm, float))
        recorded, replayed = recorded_decision(e), replayed_decision(located.result)
        out.append({
            "subtask": subtask,
            "iteration": e.get("iteration"),
            "recorded": recorded,
            "replayed": replayed,
            "changed": [k for k in DECISION_FIELDS if recorded[k] != replayed[k]],
            "images": e.get("images") or {},
        })
    return out
