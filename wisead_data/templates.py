"""Question/answer templates: one YAML per source in `templates/`, each template versioned.

A sample records the template that made it as `<id>@<version>` (e.g. `drama.risk@1`); the
build manifest lists every template used with a hash of its text.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import cache
from typing import Any

from .errors import TemplateError
from .resources import resource_dir


@dataclass(frozen=True)
class Template:
    id: str
    version: int
    question: str
    answer: str | None = None  # answer pattern, when the answer is written from numbers
    extra: dict[str, Any] = field(default_factory=dict)  # e.g. an inference prefix

    @property
    def ref(self) -> str:
        return f"{self.id}@{self.version}"

    @property
    def text_hash(self) -> str:
        text = json.dumps(
            {"question": self.question, "answer": self.answer, "extra": self.extra},
            sort_keys=True,
            ensure_ascii=False,
        )
        return hashlib.sha256(text.encode()).hexdigest()

    def manifest_entry(self) -> dict[str, Any]:
        return {"id": self.id, "version": self.version, "sha256": self.text_hash}


@cache
def load_templates(source: str) -> dict[str, Template]:
    """Templates of `source` keyed by task name, from `templates/<source>.yaml`."""
    import yaml

    path = resource_dir("templates") / f"{source}.yaml"
    if not path.is_file():
        raise TemplateError(f"{path}: template file missing; expected templates/{source}.yaml")
    doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    out: dict[str, Template] = {}
    for task, spec in (doc.get("templates") or {}).items():
        missing = [k for k in ("id", "version", "question") if k not in spec]
        if missing:
            raise TemplateError(f"{path}: template {task!r} lacks {', '.join(missing)}")
        known = {"id", "version", "question", "answer"}
        out[task] = Template(
            id=str(spec["id"]),
            version=int(spec["version"]),
            question=str(spec["question"]),
            answer=None if spec.get("answer") is None else str(spec["answer"]),
            extra={k: v for k, v in spec.items() if k not in known},
        )
    return out


def template(source: str, task: str) -> Template:
    templates = load_templates(source)
    if task not in templates:
        raise TemplateError(
            f"templates/{source}.yaml has no template for task {task!r}; "
            f"it has: {', '.join(sorted(templates)) or 'none'}"
        )
    return templates[task]
