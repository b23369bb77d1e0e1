"""Helpers of the PyBullet backend's tests: the real backend (headless), built from the setup of
workflows/cholecystectomy.yaml, and variants of that workflow written to a temporary folder.

PyBullet is an extra that ``make test`` installs; without it these tests skip, except under
``CI=true``, where a missing PyBullet is a failure.
"""

from __future__ import annotations

import copy
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
WORKFLOW = ROOT / "workflows" / "cholecystectomy.yaml"

if os.environ.get("CI") == "true":
    import pybullet  # noqa: F401 - on CI a missing PyBullet must fail, not skip
else:
    pytest.importorskip("pybullet", reason="PyBullet is not installed: pip install 'spm-automation[pybullet]' (make test does)")


def workflow_doc() -> dict:
    return yaml.safe_load(WORKFLOW.read_text())


def make_backend(options: dict | None = None, scene: dict | None = None, seed: int = 1):
    """The PyBullet backend for the workflow's setup (``options`` and ``scene`` merged over it)."""
    from spm.model.workflow import SetupSpec
    from spm_builtins.backends.phantom.scene import SceneSpec
    from spm_builtins.backends.pybullet.options import PyBulletOptions
    from spm_builtins.backends.pybullet.plugin import PyBulletBackend

    setup_doc = workflow_doc()["setup"]
    scene_doc = copy.deepcopy(setup_doc.get("scene", {}))
    for key, value in (scene or {}).items():
        scene_doc[key] = value
    setup = SetupSpec.model_validate(setup_doc)
    return PyBulletBackend(setup, PyBulletOptions.model_validate(options or {}), seed, SceneSpec.model_validate(scene_doc))


def enabled(backend):
    for arm in backend.arms.values():
        arm.enable(1.0)
        arm.home(1.0)
    return backend


def to_base(backend, arm: str, p_camera_mm) -> np.ndarray:
    """A camera-frame point (mm) in ``arm``'s base frame (m), through the scene's true hand-eye."""
    rot, t = backend.hand_eye(arm, "stereo")
    return (rot @ np.asarray(p_camera_mm, float) + t) / 1000.0


def line_px(u_mm: float, v_mm: float = 0.0, distance_mm: float = 350.0) -> list[float]:
    """Pixel of a point of the untilted, unrotated phantom plane (f = 1200 px, 640 x 480)."""
    return [319.5 + 1200.0 * u_mm / distance_mm, 239.5 + 1200.0 * v_mm / distance_mm]


def write_workflow(folder: Path, edit=None) -> Path:
    """workflows/cholecystectomy.yaml (with its lib/) copied into ``folder``; ``edit(doc)`` changes it."""
    doc = workflow_doc()
    if edit is not None:
        edit(doc)
    shutil.copytree(WORKFLOW.parent / "lib", folder / "lib")
    path = folder / "workflow.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def dissection(doc: dict) -> dict:
    """The blunt-dissection subtask of the Calot-triangle phase in ``doc``."""
    phase = next(p for p in doc["procedure"]["phases"] if p["id"] == "calot_triangle_dissection")
    return next(s for s in phase["subtasks"] if s.get("type") == "blunt_dissection")
