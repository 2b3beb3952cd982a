"""Schedule files: YAML out (:func:`write_schedule`, atomic), YAML in (:func:`load_schedule`, one line
naming the field and its line for every error), and matching a schedule to its protocol."""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import yaml

from softnash_study.config.protocol import LoadedProtocol
from softnash_study.config.schedule.design import (
    DESIGNS,
    ParticipantSchedule,
    SEED_LIMIT,
    Schedule,
    ScheduledTrial,
)
from softnash_study.config.yamlio import parse_yaml, read_text_file
from softnash_study.errors import ScheduleError, StorageError
from softnash_study.ids import ID_RULE, is_participant_id

_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_TOP_KEYS = ("study", "protocol_sha256", "design", "seed", "sequences", "modes", "generated_by", "notes", "participants")
_REQUIRED_TOP = ("study", "protocol_sha256", "design", "seed", "modes", "participants")
_PARTICIPANT_KEYS = ("id", "sequence", "trials")
_TRIAL_KEYS = ("mode", "seed")


# --------------------------------------------------------------------------- YAML out

_PLAIN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


def _scalar(text: str) -> str:
    """``text`` as a YAML scalar: plain when it reads back as the same string, else JSON-quoted."""
    if _PLAIN.match(text):
        try:
            if yaml.safe_load(text) == text:
                return text
        except yaml.YAMLError:
            pass
    return json.dumps(text)


def _flow_list(items: Sequence[str]) -> str:
    return "[" + ", ".join(_scalar(x) for x in items) + "]"


def schedule_to_yaml(schedule: Schedule) -> str:
    """The schedule as YAML text; the same schedule always gives the same bytes (no timestamps)."""
    lines = [
        "# Counterbalanced schedule made by `softnash schedule`; softnash run reads a participant's row from it.",
        "# Regenerate it (do not edit it) when the protocol changes: protocol_sha256 must match the protocol.",
        f"study: {_scalar(schedule.study)}",
        f"protocol_sha256: {schedule.protocol_sha256}",
        f"design: {schedule.design}",
        f"seed: {schedule.seed}",
        f"sequences: {schedule.sequences}",
        f"modes: {_flow_list(schedule.modes)}",
        f"generated_by: {_scalar(schedule.generated_by)}",
    ]
    if schedule.balance_notes:
        lines.append("notes:")
        lines += [f"  - {json.dumps(note)}" for note in schedule.balance_notes]
    else:
        lines.append("notes: []")
    lines.append("participants:")
    for ps in schedule.participants:
        lines.append(f"  - id: {_scalar(ps.id)}")
        lines.append(f"    sequence: {ps.sequence}")
        lines.append("    trials:")
        lines += [f"      - {{mode: {_scalar(t.mode)}, seed: {t.seed}}}" for t in ps.trials]
    return "\n".join(lines) + "\n"


def default_schedule_path(schedule: Schedule, directory: Path = Path("schedules")) -> Path:
    """``<directory>/<study>-n<N>-s<seed>.yaml``."""
    return Path(directory) / f"{schedule.study}-n{len(schedule.participants)}-s{schedule.seed}.yaml"


def write_schedule(schedule: Schedule, path: Union[str, Path], *, force: bool = False) -> Path:
    """Write :func:`schedule_to_yaml` to ``path`` atomically (temporary file, fsync, rename).

    An existing file is never replaced unless ``force``; without ``force`` the final
    step is a hard link, which fails rather than replace a file created meanwhile.

    Raises
    ------
    ScheduleError
        When ``path`` exists (and not ``force``) or is a directory.
    StorageError
        When the file cannot be written.
    """
    path = Path(path)
    if path.is_dir():
        raise ScheduleError(f"{path}: is a directory, not a schedule file")
    exists = f"{path}: already exists, not overwritten (use --force to replace it)"
    if path.exists() and not force:
        raise ScheduleError(exists)
    data = schedule_to_yaml(schedule).encode("utf-8")
    from softnash_study.storage.atomic import FolderSyncError, atomic_write  # here: h5py only when writing

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: tmp.write_bytes(data), overwrite=force)
    except FileExistsError:
        raise ScheduleError(exists) from None
    except FolderSyncError as exc:
        raise StorageError(f"{path}: schedule written, but {exc.strerror or exc}") from None
    except OSError as exc:
        raise StorageError(f"{path}: cannot write schedule: {exc.strerror or exc}") from None
    return path


# --------------------------------------------------------------------------- YAML in


class _Reader:
    """Type checks on parsed schedule data, with errors naming the field and its line."""

    def __init__(self, source: str, root: Optional[yaml.Node]):
        self.source = source
        self.root = root

    def line(self, loc: tuple) -> Optional[int]:
        """1-based line of the deepest node of the YAML tree found along ``loc``."""
        node = self.root
        for part in loc:
            if isinstance(node, yaml.MappingNode):
                nxt = next((v for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == str(part)), None)
            elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and 0 <= part < len(node.value):
                nxt = node.value[part]
            else:
                nxt = None
            if nxt is None:
                break
            node = nxt
        return None if node is None else node.start_mark.line + 1

    def fail(self, loc: tuple, msg: str) -> ScheduleError:
        n = self.line(loc)
        line = f" (line {n})" if n is not None else ""
        path = ""
        for part in loc:
            path += f"[{part}]" if isinstance(part, int) else ("." if path else "") + str(part)
        return ScheduleError(f"{self.source}: {path or '(root)'}: {msg}{line}")

    def mapping(self, value: Any, loc: tuple, *, keys: Sequence[str], required: Sequence[str]) -> dict:
        if not isinstance(value, dict):
            raise self.fail(loc, f"must be a mapping, got {_type(value)}")
        for k in value:
            if k not in keys:
                raise self.fail(loc + (k,), f"unknown key (a schedule entry here has {', '.join(keys)})")
        for k in required:
            if k not in value:
                raise self.fail(loc, f"required key {k!r} is missing")
        return value

    def string(self, value: Any, loc: tuple) -> str:
        if not isinstance(value, str) or not value:
            raise self.fail(loc, f"must be a non-empty string, got {_show(value)}")
        return value

    def integer(self, value: Any, loc: tuple, *, lo: int, hi: Optional[int] = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(loc, f"must be an integer, got {_show(value)}")
        if value < lo:
            raise self.fail(loc, f"must be >= {lo}, got {value}")
        if hi is not None and value >= hi:
            raise self.fail(loc, f"must be < {hi}, got {value}")
        return value

    def listing(self, value: Any, loc: tuple, *, nonempty: bool = True) -> list:
        if not isinstance(value, list):
            raise self.fail(loc, f"must be a list, got {_type(value)}")
        if nonempty and not value:
            raise self.fail(loc, "must not be empty")
        return value


def _type(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _show(value: Any) -> str:
    if value is None:
        return "null"
    text = json.dumps(value, default=str)
    return text if len(text) <= 60 else text[:57] + "..."


def parse_schedule(text: str, *, source: str = "<schedule>") -> Schedule:
    """Parse and check schedule YAML text (see :func:`load_schedule`)."""
    data, root = parse_yaml(text, source=source, error=ScheduleError)
    if data is None:
        raise ScheduleError(f"{source}: empty schedule file")
    r = _Reader(source, root)
    r.mapping(data, (), keys=_TOP_KEYS, required=_REQUIRED_TOP)
    study = r.string(data["study"], ("study",))
    sha = r.string(data["protocol_sha256"], ("protocol_sha256",))
    if not _SHA256.match(sha):
        raise r.fail(("protocol_sha256",), f"must be 64 lower-case hex digits, got {_show(sha)}")
    design = data["design"]
    if design not in DESIGNS + ("adaptive",):
        raise r.fail(("design",), f"must be one of {', '.join(DESIGNS + ('adaptive',))}, got {_show(design)}")
    seed = r.integer(data["seed"], ("seed",), lo=0)
    modes = [r.string(m, ("modes", i)) for i, m in enumerate(r.listing(data["modes"], ("modes",)))]
    dup = sorted({m for m in modes if modes.count(m) > 1})
    if dup:
        raise r.fail(("modes",), f"mode names must be unique, got {', '.join(dup)} more than once")
    generated_by = r.string(data["generated_by"], ("generated_by",)) if "generated_by" in data else ""
    notes = [r.string(x, ("notes", i)) for i, x in enumerate(r.listing(data.get("notes", []), ("notes",), nonempty=False))]

    people: list[ParticipantSchedule] = []
    where_id: dict[str, int] = {}
    where_seed: dict[int, tuple[int, int]] = {}
    for i, entry in enumerate(r.listing(data["participants"], ("participants",))):
        loc = ("participants", i)
        r.mapping(entry, loc, keys=_PARTICIPANT_KEYS, required=_PARTICIPANT_KEYS)
        pid = r.string(entry["id"], loc + ("id",))
        if not is_participant_id(pid):
            raise r.fail(loc + ("id",), f"{ID_RULE}, got {_show(pid)}")
        if pid in where_id:
            raise r.fail(loc + ("id",), f"{pid} appears more than once (also participants[{where_id[pid]}])")
        where_id[pid] = i
        sequence = r.integer(entry["sequence"], loc + ("sequence",), lo=1)
        trials: list[ScheduledTrial] = []
        for j, t in enumerate(r.listing(entry["trials"], loc + ("trials",))):
            tloc = loc + ("trials", j)
            r.mapping(t, tloc, keys=_TRIAL_KEYS, required=_TRIAL_KEYS)
            mode = r.string(t["mode"], tloc + ("mode",))
            if mode not in modes:
                raise r.fail(tloc + ("mode",), f"{mode} is not one of the schedule's modes ({', '.join(modes)})")
            tseed = r.integer(t["seed"], tloc + ("seed",), lo=0, hi=SEED_LIMIT)
            if tseed in where_seed:
                pi, pj = where_seed[tseed]
                raise r.fail(tloc + ("seed",), f"{tseed} repeats participants[{pi}].trials[{pj}].seed (trial seeds must be distinct)")
            where_seed[tseed] = (i, j)
            trials.append(ScheduledTrial(mode, tseed))
        got = Counter(t.mode for t in trials)
        if design == "adaptive":  # tuning trials, then the comparison: modes repeat (config.tuning.adaptive_order)
            if sorted(got) != sorted(modes):
                raise r.fail(loc + ("trials",), f"the trials of {pid} do not use each of the modes ({', '.join(modes)})")
        elif sorted(got) != sorted(modes) or any(c != 1 for c in got.values()):
            problems = [f"{m} {c} times" for m, c in got.items() if c > 1] + [f"{m} missing" for m in modes if m not in got]
            raise r.fail(loc + ("trials",), f"the order of {pid} is not a permutation of the modes: {', '.join(problems)}")
        people.append(ParticipantSchedule(pid, sequence, trials))

    n_seq = r.integer(data["sequences"], ("sequences",), lo=1) if "sequences" in data else 0
    return Schedule(
        study=study, protocol_sha256=sha, design=design, seed=seed, modes=modes, participants=people,
        balance_notes=notes, sequences=n_seq, generated_by=generated_by,
    )


def load_schedule(path: Union[str, Path]) -> Schedule:
    """Load and check a schedule YAML file.

    Raises
    ------
    ScheduleError
        One line naming the file, the field and its line: missing keys, wrong types,
        duplicate participant IDs or trial seeds, orders that are not permutations of
        the modes; missing, unreadable, binary, empty files and YAML syntax errors.
    """
    path = Path(path)
    text = read_text_file(path, what="schedule file", error=ScheduleError)
    schedule = parse_schedule(text, source=str(path))
    schedule.source = path
    return schedule


# --------------------------------------------------------------------------- matching


def _schedule_modes(p) -> list[str]:
    """The modes a schedule of protocol ``p`` holds (an adaptive one: TUNE, RECOMMENDED and the comparison mode)."""
    if p.tuning is None:
        return p.mode_names
    from softnash_study.config.tuning import adaptive_order

    return list(dict.fromkeys(adaptive_order(p.tuning, 0)))


def check_schedule_matches(schedule: Schedule, loaded_protocol: LoadedProtocol) -> None:
    """Refuse a schedule made for another protocol.

    Raises
    ------
    ScheduleError
        Saying what differs: the protocol hash (both 12-digit short hashes) and/or the
        modes missing from the schedule or not in the protocol.
    """
    problems = []
    if schedule.protocol_sha256 != loaded_protocol.sha256:
        problems.append(
            f"it was made for protocol {schedule.protocol_sha256[:12]}, not {loaded_protocol.sha256[:12]}"
        )
    want = _schedule_modes(loaded_protocol.protocol)
    missing = [m for m in want if m not in schedule.modes]
    extra = [m for m in schedule.modes if m not in want]
    if missing:
        problems.append(f"modes missing from the schedule: {', '.join(missing)}")
    if extra:
        problems.append(f"modes not in the protocol: {', '.join(extra)}")
    if problems:
        what = str(schedule.source) if schedule.source is not None else "schedule"
        proto = str(loaded_protocol.path) if loaded_protocol.path is not None else loaded_protocol.protocol.study.name
        raise ScheduleError(
            f"{what} does not match protocol {proto}: {'; '.join(problems)} "
            "(regenerate it with softnash schedule)"
        )


def find_default_schedule(loaded_protocol: LoadedProtocol, directory: Union[str, Path] = Path("schedules")) -> Optional[Path]:
    """The single ``*.yaml``/``*.yml`` file in ``directory`` made for this protocol.

    Files that cannot be read or parsed, or whose ``protocol_sha256`` differs, are
    ignored.  A file whose hash matches must also load and match completely: a broken
    schedule for this protocol is an error, not a reason to run without one.

    Returns
    -------
    Path or None
        None when no file matches (or the directory does not exist).

    Raises
    ------
    ScheduleError
        When several files match (listing them), or the matching file is malformed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return None
    matches = []
    for path in sorted(list(directory.glob("*.yaml")) + list(directory.glob("*.yml"))):
        if not path.is_file():
            continue
        try:
            data = yaml.safe_load(path.read_bytes().decode("utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError, ValueError, OverflowError, RecursionError):
            continue
        if isinstance(data, dict) and data.get("protocol_sha256") == loaded_protocol.sha256:
            matches.append(path)
    if not matches:
        return None
    if len(matches) > 1:
        raise ScheduleError(
            f"{len(matches)} schedules in {directory} match protocol {loaded_protocol.sha256[:12]}: "
            f"{', '.join(str(m) for m in matches)}; choose one with --schedule"
        )
    check_schedule_matches(load_schedule(matches[0]), loaded_protocol)
    return matches[0]


def participant_row(schedule: Schedule, participant_id: str) -> Optional[ParticipantSchedule]:
    """The row of ``participant_id`` (exact match), or None when the schedule has no such participant."""
    for ps in schedule.participants:
        if ps.id == participant_id:
            return ps
    return None
