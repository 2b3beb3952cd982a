"""Questionnaire definitions as YAML data: schema, built-ins, protocol replacement/extension, scoring.

A questionnaire file (``soas.yaml``, ``tlx.yaml`` in this package, or a protocol's
own) is validated by :class:`Questionnaire`; unknown keys are refused.  A protocol
lists ``questionnaires: [{name: soas}, {name: tlx}]``; an entry's ``file`` replaces the
built-in definition and ``extra_items_file`` appends items to it
(:func:`load_questionnaires`).

Scoring (:func:`score`) is the same for every questionnaire: with the scale
``[min, max]`` and item values ``v_i`` (i = 1..n),

    r_i = min + max - v_i   if item i is marked ``reverse: true``, else  r_i = v_i
    score = (1/n) * sum_i r_i

SoAS: the mean on 1..7 after reversal of its negatively worded items.  NASA-TLX:
no item is reversed (Performance is anchored Perfect = 0 .. Failure = 100), so the
score is the unweighted mean of the six subscales (Raw TLX).

Errors in a file raise :class:`QuestionnaireError` with one line naming the file,
the field and the line, e.g. ``soas.yaml: items[2].reverse: must be a valid
boolean, got "maybe" (line 14)``.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

import yaml
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt, ValidationError, model_validator

from softnash_study.config.yamlio import format_validation_error, parse_yaml, read_text_file
from softnash_study.errors import ProtocolError
from softnash_study.questionnaires._yaml import line_suffix
from softnash_study.records import QuestionnaireResult

#: Questionnaires shipped with the package (``<name>.yaml`` next to this module).
BUILTIN_NAMES: tuple[str, ...] = ("soas", "tlx")

_ID = r"^[a-z][a-z0-9_]*$"


class QuestionnaireError(ProtocolError):
    """A questionnaire definition (built-in, replacement or extra-items file) that does not load or validate.

    A subclass of :class:`~softnash_study.errors.ProtocolError` (an ``InputError``,
    exit 2): the item files are part of the protocol that names them.
    """


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Scale(_Model):
    """The response scale shared by all items: integers ``min, min+step, ..., max``.

    ``anchors`` labels scale points (value -> text); the points ``min`` and ``max``
    must be labelled, intermediate labels are optional (SoAS labels all seven
    points, NASA-TLX only the ends).
    """

    min: StrictInt
    max: StrictInt
    step: StrictInt = Field(1, ge=1)
    anchors: dict[StrictInt, str]

    @model_validator(mode="after")
    def _consistent(self) -> "Scale":
        if self.min >= self.max:
            raise ValueError(f"min must be < max, got {self.min} >= {self.max}")
        if (self.max - self.min) % self.step:
            raise ValueError(f"max - min must be a multiple of step, got {self.max} - {self.min} and step {self.step}")
        for value in self.anchors:
            if not self.allows(value):
                raise ValueError(f"anchor {value} is not a scale point ({self.describe()})")
        missing = [v for v in (self.min, self.max) if v not in self.anchors]
        if missing:
            raise ValueError(f"anchors must label min and max, missing {', '.join(map(str, missing))}")
        return self

    @property
    def values(self) -> tuple[int, ...]:
        """The allowed responses ``min, min+step, ..., max``."""
        return tuple(range(self.min, self.max + 1, self.step))

    def allows(self, value: Any) -> bool:
        """True for an integer (not a bool) on the scale."""
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            return False
        v = int(value)
        return self.min <= v <= self.max and (v - self.min) % self.step == 0

    def describe(self) -> str:
        """The allowed values in words: ``a whole number in 1..7`` or ``a multiple of 5 in 0..100``."""
        if self.step == 1:
            return f"a whole number in {self.min}..{self.max}"
        if self.min % self.step == 0:
            return f"a multiple of {self.step} in {self.min}..{self.max}"
        return f"one of {self.min}, {self.min + self.step}, ..., {self.max} (steps of {self.step})"

    def short(self) -> str:
        """Compact allowed values for a prompt: ``1-7`` or ``0-100 in steps of 5``."""
        text = f"{self.min}-{self.max}"
        return text if self.step == 1 else f"{text} in steps of {self.step}"


class Item(_Model):
    """One question.  ``low``/``high`` replace the scale's labels of ``min``/``max`` for this item."""

    id: str = Field(pattern=_ID, description="Stable id, e.g. soas_01 or tlx_mental; used in files and exports.")
    text: str = Field(min_length=1, description="The statement or question shown to the participant.")
    label: Optional[str] = Field(None, min_length=1, description="Short name for the summary table (default: the text).")
    low: Optional[str] = Field(None, min_length=1, description="Label of the scale minimum for this item.")
    high: Optional[str] = Field(None, min_length=1, description="Label of the scale maximum for this item.")
    reverse: StrictBool = Field(False, description="Negatively worded: scored as min + max - value.")


class Questionnaire(_Model):
    """A questionnaire definition: the root of ``soas.yaml``, ``tlx.yaml`` or a protocol's replacement file."""

    name: str = Field(pattern=_ID, description="Questionnaire id: soas, tlx or a custom one.")
    title: str = Field(min_length=1, description="Shown above the questions.")
    instructions: str = Field("", description="Shown once before the first question.")
    scale: Scale
    items: list[Item] = Field(min_length=1)

    @property
    def item_ids(self) -> list[str]:
        return [it.id for it in self.items]

    @property
    def reverse_flags(self) -> list[bool]:
        return [it.reverse for it in self.items]

    @property
    def n_items(self) -> int:
        return len(self.items)

    def anchors(self, item: Item) -> dict[int, str]:
        """Labelled scale points for ``item``: the scale's anchors with the item's ``low``/``high`` overrides."""
        out = dict(sorted(self.scale.anchors.items()))
        if item.low is not None:
            out[self.scale.min] = item.low
        if item.high is not None:
            out[self.scale.max] = item.high
        return out

    def value_problem(self, value: Any) -> Optional[str]:
        """``None`` if ``value`` is an allowed response, else ``must be <allowed values>``."""
        return None if self.scale.allows(value) else f"must be {self.scale.describe()}"

    @property
    def sha256(self) -> str:
        """Hash of the effective definition (canonical JSON), for provenance of stored answers."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()


class ExtraItems(_Model):
    """Root of an ``extra_items_file``: items appended to a questionnaire (on its scale)."""

    name: Optional[str] = Field(None, pattern=_ID, description="Optional: the questionnaire these items extend (checked).")
    items: list[Item] = Field(min_length=1)


# --------------------------------------------------------------------------- scoring


def scored_values(questionnaire: Questionnaire, values: Sequence[int]) -> list[int]:
    """Item values after reversal: ``r_i = min + max - v_i`` for reverse items, else ``v_i``.

    Raises
    ------
    QuestionnaireError
        If the number of values differs from the number of items or a value is not on the scale.
    """
    q = questionnaire
    if len(values) != q.n_items:
        raise QuestionnaireError(f"{q.name}: expected {q.n_items} values, got {len(values)}")
    lo, hi = q.scale.min, q.scale.max
    out = []
    for item, v in zip(q.items, values):
        problem = q.value_problem(v)
        if problem:
            raise QuestionnaireError(f"{q.name}.{item.id}: {problem}, got {v!r}")
        out.append(lo + hi - int(v) if item.reverse else int(v))
    return out


def score(questionnaire: Questionnaire, values: Sequence[int]) -> float:
    """Questionnaire score: the mean of the item values after reversal.

    ``score = (1/n) * sum_i r_i`` with ``r_i = min + max - v_i`` for items marked
    ``reverse: true`` and ``r_i = v_i`` otherwise.  SoAS: 1..7 (higher: more agency);
    NASA-TLX: Raw TLX 0..100 (higher: more workload).
    """
    r = scored_values(questionnaire, values)
    return math.fsum(r) / len(r)


def build_result(
    questionnaire: Questionnaire,
    values: Sequence[int],
    *,
    response_times_s: Optional[Sequence[float]] = None,
    scripted: bool,
    attrs: Optional[Mapping[str, Any]] = None,
) -> QuestionnaireResult:
    """A complete :class:`~softnash_study.records.QuestionnaireResult` with its score (times default to NaN)."""
    times = [math.nan] * questionnaire.n_items if response_times_s is None else [float(t) for t in response_times_s]
    if len(times) != questionnaire.n_items:
        raise QuestionnaireError(f"{questionnaire.name}: expected {questionnaire.n_items} response times, got {len(times)}")
    return QuestionnaireResult(
        name=questionnaire.name,
        item_ids=questionnaire.item_ids,
        values=[int(v) for v in values],
        response_times_s=times,
        score=score(questionnaire, values),
        scripted=scripted,
        complete=True,
        reverse_scored=questionnaire.reverse_flags,
        attrs={"definition_sha256": questionnaire.sha256, **dict(attrs or {})},
    )


# --------------------------------------------------------------------------- loading


def _validation_message(exc: ValidationError, root: Optional[yaml.Node], *, source: str) -> str:
    msg = format_validation_error(exc, root).replace("(not in the protocol schema)", "(not in the questionnaire schema)")
    return f"{source}: {msg}"


def _parse(text: str, *, source: str) -> tuple[Any, Optional[yaml.Node]]:
    data, root = parse_yaml(text, source=source, error=QuestionnaireError)
    if data is None:
        raise QuestionnaireError(f"{source}: empty questionnaire file")
    if not isinstance(data, dict):
        raise QuestionnaireError(f"{source}: must be a YAML mapping at the top level, got {type(data).__name__}")
    return data, root


def _check_unique_ids(items: Sequence[Item], *, source: str, root: Optional[yaml.Node], offset: int = 0,
                      taken: Iterable[str] = ()) -> None:
    seen = set(taken)
    for i, item in enumerate(items):
        if item.id in seen:
            raise QuestionnaireError(
                f"{source}: items[{i}].id: duplicate item id {item.id!r}{line_suffix(root, ('items', i, 'id'))}")
        seen.add(item.id)


def parse_questionnaire(text: str, *, source: str) -> Questionnaire:
    """Validate questionnaire YAML text; errors read ``<source>: <field>: <reason>, got <value> (line N)``."""
    data, root = _parse(text, source=source)
    try:
        q = Questionnaire.model_validate(data)
    except ValidationError as exc:
        raise QuestionnaireError(_validation_message(exc, root, source=source)) from None
    _check_unique_ids(q.items, source=source, root=root)
    return q


def load_questionnaire_file(path: Union[str, Path], *, expected_name: Optional[str] = None) -> Questionnaire:
    """Load a full questionnaire definition; with ``expected_name`` its ``name`` must match."""
    path = Path(path)
    text = read_text_file(path, what="questionnaire file", error=QuestionnaireError)
    q = parse_questionnaire(text, source=str(path))
    if expected_name is not None and q.name != expected_name:
        _, root = _parse(text, source=str(path))
        raise QuestionnaireError(
            f"{path}: name: must be {expected_name!r} (the protocol's questionnaire), got {q.name!r}{line_suffix(root, ('name',))}")
    return q


def builtin_questionnaire(name: str) -> Questionnaire:
    """The built-in definition of ``soas`` or ``tlx`` (package data ``<name>.yaml``)."""
    if name not in BUILTIN_NAMES:
        raise QuestionnaireError(f"unknown built-in questionnaire {name!r} (built-in: {', '.join(BUILTIN_NAMES)})")
    res = resources.files("softnash_study.questionnaires").joinpath(f"{name}.yaml")
    return parse_questionnaire(res.read_text(encoding="utf-8"), source=f"built-in {name}.yaml")


def extend_questionnaire(questionnaire: Questionnaire, path: Union[str, Path]) -> Questionnaire:
    """Append the items of an extra-items file (``items: [...]``, optional ``name``) to ``questionnaire``.

    The new items use the questionnaire's scale; their ids must differ from the existing ones.
    """
    path = Path(path)
    text = read_text_file(path, what="extra items file", error=QuestionnaireError)
    data, root = _parse(text, source=str(path))
    try:
        extra = ExtraItems.model_validate(data)
    except ValidationError as exc:
        raise QuestionnaireError(_validation_message(exc, root, source=str(path))) from None
    if extra.name is not None and extra.name != questionnaire.name:
        raise QuestionnaireError(
            f"{path}: name: these items extend {questionnaire.name!r}, got {extra.name!r}{line_suffix(root, ('name',))}")
    _check_unique_ids(extra.items, source=str(path), root=root, taken=questionnaire.item_ids)
    return questionnaire.model_copy(update={"items": [*questionnaire.items, *extra.items]})


def _ref_fields(ref: Any) -> tuple[str, Optional[str], Optional[str]]:
    if isinstance(ref, str):
        return ref, None, None
    if isinstance(ref, Mapping):
        return ref["name"], ref.get("file"), ref.get("extra_items_file")
    return ref.name, getattr(ref, "file", None), getattr(ref, "extra_items_file", None)


def load_questionnaires(refs: Sequence[Any], *, base_dir: Union[str, Path]) -> list[Questionnaire]:
    """The protocol's questionnaires, in protocol order.

    Parameters
    ----------
    refs
        The protocol's ``questionnaires`` list (:class:`~softnash_study.config.protocol.QuestionnaireRef`;
        plain names or mappings with the same keys are accepted too).
    base_dir
        Folder of the protocol file; relative ``file`` / ``extra_items_file`` paths are resolved against it.

    Returns
    -------
    list[Questionnaire]
        For each ref: the ``file`` definition if given (its ``name`` must match), else the
        built-in one; then the ``extra_items_file`` items appended.
    """
    base = Path(base_dir)
    out: list[Questionnaire] = []
    seen: set[str] = set()
    for i, ref in enumerate(refs):
        name, file, extra = _ref_fields(ref)
        if name in seen:
            raise QuestionnaireError(f"questionnaires[{i}].name: {name!r} is listed twice")
        seen.add(name)
        if file is not None:
            q = load_questionnaire_file(base / file, expected_name=name)
        elif name in BUILTIN_NAMES:
            q = builtin_questionnaire(name)
        else:
            raise QuestionnaireError(
                f"questionnaires[{i}].name: unknown questionnaire {name!r} (built-in: {', '.join(BUILTIN_NAMES)}); "
                "a custom questionnaire needs a 'file'")
        if extra is not None:
            q = extend_questionnaire(q, base / extra)
        out.append(q)
    return out
