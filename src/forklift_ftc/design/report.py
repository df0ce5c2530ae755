"""Design reports: every check with its verdict, the numbers and the section of docs/theory.md."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Check:
    """One verified design condition.

    Attributes
    ----------
    name : str            short identifier, e.g. ``"rank(Cb Fb) = q"``
    passed : bool         verdict
    value : object        the measured number(s)
    requirement : str     what was required
    section : str         section of docs/theory.md, e.g. ``"§4.2"``
    detail : str          plain-language reason/remedy when it fails
    """

    name: str
    passed: bool
    value: object
    requirement: str
    section: str
    detail: str = ""

    def to_dict(self) -> dict:
        return {"name": self.name, "passed": bool(self.passed), "value": _jsonable(self.value),
                "requirement": self.requirement, "section": self.section, "detail": self.detail}


@dataclass(frozen=True)
class DesignReport:
    """A list of checks plus named quantities (poles, norms, ...) of a design."""

    title: str
    checks: tuple[Check, ...]
    quantities: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """True when every check passed."""
        return all(c.passed for c in self.checks)

    def failed(self) -> list[Check]:
        """The checks that failed."""
        return [c for c in self.checks if not c.passed]

    def to_dict(self) -> dict:
        return {"title": self.title, "passed": self.passed, "checks": [c.to_dict() for c in self.checks],
                "quantities": {k: _jsonable(v) for k, v in self.quantities.items()}}

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)

    def to_text(self) -> str:
        """Human-readable report."""
        lines = [self.title, "=" * len(self.title)]
        for c in self.checks:
            mark = "PASS" if c.passed else "FAIL"
            lines.append(f"[{mark}] {c.name} ({c.section}): {_fmt(c.value)}; required {c.requirement}")
            if c.detail and not c.passed:
                lines.append(f"       -> {c.detail}")
        for k, v in self.quantities.items():
            lines.append(f"  {k}: {_fmt(v)}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_text()


def _jsonable(v):
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (complex, np.complexfloating)):
        return [float(v.real), float(v.imag)] if v.imag != 0 else float(v.real)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    return v


def _fmt(v) -> str:
    if isinstance(v, np.ndarray) and v.ndim <= 1:
        return np.array2string(v, precision=4, separator=", ", max_line_width=120)
    if isinstance(v, np.ndarray):
        return f"array{v.shape}"
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    if isinstance(v, (list, tuple)) and v and all(isinstance(x, (float, int, complex, np.number)) for x in v):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return str(v)
