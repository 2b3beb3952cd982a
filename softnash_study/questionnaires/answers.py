"""Scripted questionnaire answers (``softnash run --answers FILE``): pilots and tests without a terminal.

File format (YAML mapping; see docs/questionnaires.md):

* top-level ``<questionnaire name>: [values in item order]`` -- the answers for every trial;
* ``trials: {<trial number>: {<questionnaire name>: [values]}, ...}`` -- answers for
  particular trials (1-based schedule position).  A trial listed there uses its own
  lists and falls back to the top-level list for any questionnaire it leaves out.

Trial numbers go only under ``trials:``; integer keys at the top level are refused
(with that hint).  Every list is checked against its questionnaire's items: the
count, whole numbers, range and step.  Errors are one line naming the file, the
field, the item and the line, e.g.
``a.yaml: answers.tlx[3] (tlx_performance): must be a multiple of 5 in 0..100, got 42 (line 2)``
(list indices are 0-based).  A trial that has no answers (not listed and no
top-level answers) is an :class:`~softnash_study.errors.AnswersError` when it is asked for.
"""

from __future__ import annotations

import numbers
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

import yaml

from softnash_study.config.yamlio import parse_yaml, read_text_file
from softnash_study.errors import AnswersError
from softnash_study.questionnaires._yaml import line_suffix
from softnash_study.questionnaires.items import Questionnaire, build_result
from softnash_study.records import QuestionnaireResult

Values = tuple[int, ...]


def _trial_number(key: Any) -> Optional[int]:
    if isinstance(key, bool):
        return None
    if isinstance(key, int):
        return key
    if isinstance(key, str) and key.strip().isdigit():
        return int(key)
    return None


class ScriptedAnswers:
    """Validated scripted answers: top-level ``default`` lists and per-trial ``trials`` lists.

    Use :meth:`load`; :meth:`for_trial` gives the scored results of one trial.
    """

    def __init__(self, *, questionnaires: Sequence[Questionnaire], default: Mapping[str, Values],
                 trials: Mapping[int, Mapping[str, Values]], source: str):
        self.questionnaires = list(questionnaires)
        self.default = dict(default)
        self.trials = {int(k): dict(v) for k, v in trials.items()}
        self.source = source

    @property
    def keyed(self) -> bool:
        """True if the file has a ``trials:`` section."""
        return bool(self.trials)

    # ------------------------------------------------------------------ loading

    @classmethod
    def load(cls, path: Union[str, Path], questionnaires: Sequence[Questionnaire]) -> "ScriptedAnswers":
        """Read and validate an answers file against ``questionnaires`` (raises :class:`AnswersError`)."""
        path = Path(path)
        text = read_text_file(path, what="answers file", error=AnswersError)
        data, root = parse_yaml(text, source=str(path), error=AnswersError)
        return cls.from_data(data, questionnaires, source=str(path), root=root)

    @classmethod
    def from_data(cls, data: Any, questionnaires: Sequence[Questionnaire], *, source: str = "<answers>",
                  root: Optional[yaml.Node] = None) -> "ScriptedAnswers":
        """Validate already-parsed answers data (``root``: its YAML node tree, for line numbers)."""
        by_name = {q.name: q for q in questionnaires}
        names = ", ".join(by_name) or "none"

        def fail(loc: tuple, message: str, *, item: Optional[str] = None) -> AnswersError:
            path = "answers" + "".join(f"[{p}]" if isinstance(p, int) and not isinstance(p, bool) else f".{p}" for p in loc)
            named = f" ({item})" if item else ""
            return AnswersError(f"{source}: {path}{named}: {message}{line_suffix(root, loc)}")

        if data is None:
            raise AnswersError(f"{source}: empty answers file")
        if not isinstance(data, dict):
            raise AnswersError(f"{source}: answers must be a YAML mapping at the top level, got {type(data).__name__}")

        def lists(mapping: dict, loc: tuple) -> dict[str, Values]:
            out: dict[str, Values] = {}
            for key, values in mapping.items():
                if key not in by_name:
                    raise fail((*loc, str(key)), f"unknown questionnaire (this protocol has {names})")
                out[key] = cls._check_values(by_name[key], values, loc=(*loc, key), fail=fail)
            return out

        default_part: dict = {}
        trials_part: Any = None
        for key, value in data.items():
            if key == "trials":
                trials_part = value
            elif _trial_number(key) is not None:
                raise fail((str(key),), f"trial numbers go under 'trials:' (trials: {{{key}: {{...}}}})")
            else:
                default_part[key] = value
        default = lists(default_part, ())

        trials: dict[int, dict[str, Values]] = {}
        if trials_part is not None:
            if not isinstance(trials_part, dict) or not trials_part:
                raise fail(("trials",), "must be a non-empty mapping of trial number to answers")
            for key, entry in trials_part.items():
                number = _trial_number(key)
                if number is None or number < 1:
                    raise fail(("trials", str(key)), "trial numbers must be whole numbers >= 1")
                if number in trials:
                    raise fail(("trials", str(key)), f"trial {number} is listed twice")
                if not isinstance(entry, dict) or not entry:
                    raise fail(("trials", str(key)), f"must be a mapping of questionnaire name to values ({names})")
                trials[number] = lists(entry, ("trials", str(key)))
                for name in by_name:
                    if name not in trials[number] and name not in default:
                        raise fail(("trials", str(key)), f"no answers for {name}, and no top-level {name} answers to fall back on")
        if not trials:
            missing = [n for n in by_name if n not in default]
            if missing:
                raise AnswersError(f"{source}: answers: no answers for {', '.join(missing)} (this protocol has {names})")
        return cls(questionnaires=questionnaires, default=default, trials=trials, source=source)

    @staticmethod
    def _check_values(q: Questionnaire, values: Any, *, loc: tuple, fail) -> Values:
        n = q.n_items
        if not isinstance(values, list):
            raise fail(loc, f"must be a list of {n} values ({q.item_ids[0]}..{q.item_ids[-1]}), got {values!r}")
        if len(values) != n:
            raise fail(loc, f"expected {n} values ({q.item_ids[0]}..{q.item_ids[-1]}), got {len(values)}")
        for i, (item, v) in enumerate(zip(q.items, values)):
            problem = q.value_problem(v) if isinstance(v, numbers.Integral) and not isinstance(v, bool) else \
                f"must be {q.scale.describe()}"
            if problem:
                raise fail((*loc, i), f"{problem}, got {v!r}", item=item.id)
        return tuple(int(v) for v in values)

    # ------------------------------------------------------------------ use

    def values_for(self, trial_index: int) -> dict[str, Values]:
        """Raw values per questionnaire for trial ``trial_index`` (1-based), in questionnaire order."""
        if isinstance(trial_index, bool) or not isinstance(trial_index, numbers.Integral) or trial_index < 1:
            raise AnswersError(f"trial number must be a whole number >= 1, got {trial_index!r}")
        entry = self.trials.get(int(trial_index), {})
        out: dict[str, Values] = {}
        for q in self.questionnaires:
            values = entry.get(q.name, self.default.get(q.name))
            if values is None:
                listed = ", ".join(map(str, sorted(self.trials))) or "none"
                raise AnswersError(
                    f"{self.source}: answers: no answers for trial {trial_index} (trials listed: {listed}; "
                    f"no top-level {q.name} answers)")
            out[q.name] = values
        return out

    def for_trial(self, trial_index: int) -> dict[str, QuestionnaireResult]:
        """Scored results for trial ``trial_index`` (1-based): ``scripted=True``, response times NaN."""
        values = self.values_for(trial_index)
        return {
            q.name: build_result(q, values[q.name], scripted=True, attrs={"answers_file": self.source})
            for q in self.questionnaires
        }
