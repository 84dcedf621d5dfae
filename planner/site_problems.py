"""What is wrong with a site file: problems with their field path and YAML line, and the one
error that lists them all (:class:`SiteConfigError`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import yaml
from pydantic import BaseModel
from pydantic_core import ErrorDetails

from .site_schema import (
    SiteConfig,
)

Loc = tuple[str | int, ...]
"""A field path into the site file: keys and list indices."""


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a site file: where (field path, YAML line) and what."""

    loc: Loc
    message: str
    line: int | None = None

    @property
    def path(self) -> str:
        """Dotted field path, list indices in brackets: ``fleet[1].sysid``."""
        out = ""
        for part in self.loc:
            out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
        return out or "<file>"

    def __str__(self) -> str:
        where = self.path + (f" (line {self.line})" if self.line else "")
        return f"{where}: {self.message}"


class SiteConfigError(ValueError):
    """A site file that cannot be used; ``problems`` lists every issue found."""

    def __init__(self, source: str | Path, problems: list[Problem]):
        self.source = str(source)
        # file order reads best; problems without a line (file-level) go last
        self.problems = sorted(problems, key=lambda p: (p.line is None, p.line or 0))
        n = len(self.problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(
            f"site config {self.source} is not valid ({n} problem{'s' * (n != 1)}):\n{lines}"
        )


class ProblemReport:
    """Collects problems, filling in YAML line numbers from the composed node tree."""

    def __init__(self, root: yaml.Node | None):
        self.root = root
        self.problems: list[Problem] = []

    def add(self, loc: Loc, message: str) -> None:
        self.problems.append(Problem(tuple(loc), message, _line_of(self.root, loc)))

    def __bool__(self) -> bool:
        return bool(self.problems)

    def mark(self) -> int:
        """A position to ask :meth:`added_since` about (checks must not depend on others)."""
        return len(self.problems)

    def added_since(self, mark: int) -> bool:
        return len(self.problems) > mark


# -- YAML with line numbers --------------------------------------------------------------------
def _line_of(root: yaml.Node | None, loc: Loc) -> int | None:
    """1-based line of the deepest node along ``loc`` (a missing key gives its parent's line).

    Parts that do not match the tree (pydantic's union/validator tags) are skipped.
    """
    if root is None:
        return None
    node, line = root, root.start_mark.line + 1
    for part in loc:
        if isinstance(node, yaml.MappingNode) and isinstance(part, str):
            for key, value in node.value:
                if isinstance(key, yaml.ScalarNode) and key.value == part:
                    node, line = value, key.start_mark.line + 1
                    break
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) \
                and 0 <= part < len(node.value):
            node = node.value[part]
            line = node.start_mark.line + 1
    return line


def _duplicate_keys(node: yaml.Node, loc: Loc, report: ProblemReport) -> None:
    """YAML silently keeps the last of two equal keys; a site file must not say two things."""
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            name = key.value if isinstance(key, yaml.ScalarNode) else None
            if name is not None and name in seen:
                report.problems.append(
                    Problem(
                        (*loc, name),
                        f"key appears twice (lines {seen[name]} and {key.start_mark.line + 1}); "
                        "expected each key once",
                        key.start_mark.line + 1,
                    )
                )
            elif name is not None:
                seen[name] = key.start_mark.line + 1
            _duplicate_keys(value, (*loc, name) if name is not None else loc, report)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _duplicate_keys(item, (*loc, i), report)


def parse_yaml(text: str, source: str) -> tuple[Any, yaml.Node | None]:
    """Data and node tree of a YAML document, or SiteConfigError for syntax/duplicate keys."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        reason = getattr(exc, "problem", None) or str(exc)
        raise SiteConfigError(source, [Problem((), f"not valid YAML: {reason}", line)]) from None
    report = ProblemReport(root)
    if root is not None:
        _duplicate_keys(root, (), report)
    if not isinstance(data, dict):
        report.add((), f"expected a mapping of site fields, got {type(data).__name__}")
    if report:
        raise SiteConfigError(source, report.problems)
    return data, root


# -- pydantic errors -> problems ---------------------------------------------------------------
def _model_at(loc: Loc) -> type[BaseModel] | None:
    """The schema model that a field path points into (for listing the allowed keys)."""
    model: type[BaseModel] | None = SiteConfig
    for part in loc:
        if isinstance(part, int) or model is None:
            continue
        info = model.model_fields.get(part)
        model = _find_model(info.annotation) if info is not None else None
    return model


def _find_model(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _find_model(arg)
        if found is not None:
            return found
    return None


def pydantic_problem(err: ErrorDetails, report: ProblemReport) -> None:
    loc = tuple(err["loc"])
    kind, msg = err["type"], err["msg"]
    if kind == "missing":
        message = "required field is missing"
    elif kind == "extra_forbidden":
        model = _model_at(loc[:-1])
        allowed = ", ".join(model.model_fields) if model else "?"
        message = f"unknown field (expected one of: {allowed})"
    else:
        message = msg.removeprefix("Value error, ")
        if "got" not in message:
            message += f", got {_short(err.get('input'))}"
    report.add(loc, message)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
