"""Perception components: what the cameras tell the subtasks.

Components are registered through the ``spm_register_perception`` hook. Each result carries a
confidence in [0, 1] and the reason behind it; a subtask that gets a result below its threshold
refuses instead of guessing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from pydantic import BaseModel


@dataclass
class PerceptionResult:
    """The outcome of one perception call; ``data`` holds the component's own outputs."""

    component: str
    confidence: float
    reason: str | None = None
    data: dict[str, Any] = field(default_factory=dict)

    def accepted(self, threshold: float) -> bool:
        return self.confidence >= threshold

    def to_json(self) -> dict:
        return {"component": self.component, "confidence": round(self.confidence, 4), "reason": self.reason, **self.data}


class PerceptionPlugin:
    """Subclass and set ``name``, ``summary``, ``Params``; implement :meth:`process`."""

    name: ClassVar[str]
    summary: ClassVar[str]
    Params: ClassVar[type[BaseModel]]

    def process(self, frame: Any, params: Any) -> PerceptionResult:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe(self) -> dict:
        return {
            "kind": "perception",
            "name": self.name,
            "summary": self.summary,
            "doc": (type(self).__doc__ or "").strip(),
            "params_schema": self.Params.model_json_schema(),
        }
