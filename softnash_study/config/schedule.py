"""Counterbalanced schedules: which participant runs which modes in which order, with which trial seeds.

A schedule is fixed before the first session and stored as YAML next to the
protocol (``schedules/*.yaml``); ``softnash run`` reads a participant's row from it.

Designs
-------
``williams``
    Balanced Latin square (Williams 1949).  For ``n`` modes the first row is
    ``c = (0, 1, n-1, 2, n-2, 3, ...)``, i.e. ``c_0 = 0`` and for ``j >= 1``
    ``c_j = (j+1)//2`` (``j`` odd) or ``n - j//2`` (``j`` even); row ``i`` is
    ``r_ij = (c_j + i) mod n``.  Even ``n`` gives ``n`` rows, odd ``n`` the ``n`` rows
    followed by their mirror images (``2n`` rows).  Within the full block each mode
    appears equally often at each position and each ordered pair ``(a, b)``, ``a != b``,
    is adjacent (``a`` directly followed by ``b``) equally often: once (even ``n``) or
    twice (odd ``n``).
``latin``
    Cyclic Latin square ``r_ij = (i + j) mod n``: positions balanced, carryover not
    (mode ``s`` is always followed by ``s + 1``).
``random``
    An independent seeded random permutation per participant (no balance).

Which mode label stands for which design symbol, and the order of the design's
rows, are drawn from the seed.  Participant ``k`` (0-based) gets row ``k mod R`` of
the shuffled design (``R`` rows), so the first ``R`` participants form one complete
block, the next ``R`` the second, and so on.  A schedule for more participants
extends one for fewer: ``P01..P12`` are the same in the 12- and the 16-participant
schedule of the same protocol and seed (orders and trial seeds).

Trial seeds
-----------
One seed per (participant, trial), ``0 <= seed < 2**31``, drawn in participant-major
order from ``SeedSequence(seed, spawn_key=(_KEY_TRIAL_SEEDS,))`` (each 32-bit word
shifted right by one bit), skipping values already drawn, so all seeds of a schedule
are distinct and the draw is prefix-stable.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence, Union

import numpy as np
import yaml

from softnash_study import __version__
from softnash_study.config.protocol import LoadedProtocol
from softnash_study.config.yamlio import parse_yaml, read_text_file
from softnash_study.errors import InputError, ScheduleError, StorageError
from softnash_study.ids import ID_RULE, check_participant_id, is_participant_id

DESIGNS = ("williams", "latin", "random")
#: Largest participant count :func:`make_schedule` accepts (guards against typos such as 1200).
MAX_PARTICIPANTS = 10_000
#: Trial seeds are drawn from [0, SEED_LIMIT).
SEED_LIMIT = 2**31

# Spawn keys separating the random streams derived from one study seed.  Changing one
# changes every schedule made from then on.
_KEY_DESIGN = 0x5C4ED
_KEY_TRIAL_SEEDS = 0x5EED5
_KEY_PILOT = 0x91107

_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_TOP_KEYS = ("study", "protocol_sha256", "design", "seed", "sequences", "modes", "generated_by", "notes", "participants")
_REQUIRED_TOP = ("study", "protocol_sha256", "design", "seed", "modes", "participants")
_PARTICIPANT_KEYS = ("id", "sequence", "trials")
_TRIAL_KEYS = ("mode", "seed")


# --------------------------------------------------------------------------- data


class ScheduledTrial(NamedTuple):
    """One planned trial: the mode and the seed of its target path."""

    mode: str
    seed: int


@dataclass
class ParticipantSchedule:
    """One participant's planned trials, in order.

    ``sequence`` is the 1-based row number of the (unshuffled) design this order came
    from; participants with the same number have the same order.  0 marks a pilot
    order that comes from no design (:func:`pilot_schedule`).
    """

    id: str
    sequence: int
    trials: list[ScheduledTrial]

    @property
    def modes(self) -> list[str]:
        return [t.mode for t in self.trials]

    @property
    def seeds(self) -> list[int]:
        return [t.seed for t in self.trials]


@dataclass
class Schedule:
    """A counterbalanced schedule of a study (see the module docstring)."""

    study: str
    protocol_sha256: str
    design: str
    seed: int
    modes: list[str]
    participants: list[ParticipantSchedule]
    balance_notes: list[str] = field(default_factory=list)
    #: number of distinct sequences (rows) of the design; for ``random`` the participant count
    sequences: int = 0
    generated_by: str = ""
    #: the file it was loaded from (not part of equality)
    source: Optional[Path] = field(default=None, compare=False)

    @property
    def participant_ids(self) -> list[str]:
        return [p.id for p in self.participants]


class BalanceCounts(NamedTuple):
    """Counts over a set of orders of ``n`` modes (symbols ``0..n-1``).

    ``position[s, j]``: how often symbol ``s`` is at position ``j``;
    ``carryover[a, b]``: how often ``a`` is directly followed by ``b``.
    """

    position: np.ndarray
    carryover: np.ndarray


def balance_counts(orders: Sequence[Sequence[int]], n: int) -> BalanceCounts:
    """Position and first-order carryover counts of ``orders`` (see :class:`BalanceCounts`)."""
    position = np.zeros((n, n), dtype=int)
    carryover = np.zeros((n, n), dtype=int)
    for row in orders:
        for j, s in enumerate(row):
            position[s, j] += 1
        for a, b in zip(row[:-1], row[1:]):
            carryover[a, b] += 1
    return BalanceCounts(position, carryover)


# --------------------------------------------------------------------------- designs


def _check_n(n: Any) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"number of modes: must be an integer >= 1, got {n!r}")
    return int(n)


def williams_design(n: int) -> list[list[int]]:
    """The Williams balanced Latin square for ``n`` symbols.

    First row ``c = (0, 1, n-1, 2, n-2, ...)``: ``c_0 = 0``, ``c_j = (j+1)//2`` for odd
    ``j`` and ``n - j//2`` for even ``j >= 2``; row ``i`` is ``(c_j + i) mod n``.  Even
    ``n``: these ``n`` rows.  Odd ``n``: the ``n`` rows then their reversals (``2n``
    rows).  Every symbol appears once per position in each set of ``n`` rows, and every
    ordered pair ``(a, b)``, ``a != b``, is adjacent once (even ``n``) or twice (odd
    ``n``) in the full design: ``R (n-1)`` adjacencies over ``n (n-1)`` pairs.
    ``n = 1`` gives the single row ``[0]`` (its mirror image is the same row).
    """
    n = _check_n(n)
    first = [0] + [(j + 1) // 2 if j % 2 else n - j // 2 for j in range(1, n)]
    rows = [[(c + i) % n for c in first] for i in range(n)]
    if n % 2 and n > 1:
        rows += [row[::-1] for row in rows]
    return rows


def latin_design(n: int) -> list[list[int]]:
    """The cyclic Latin square ``r_ij = (i + j) mod n`` (``n`` rows; positions balanced, carryover not)."""
    n = _check_n(n)
    return [[(i + j) % n for j in range(n)] for i in range(n)]


def random_orders(n: int, *, count: int, rng: np.random.Generator) -> list[list[int]]:
    """``count`` independent uniformly random permutations of ``0..n-1`` drawn from ``rng``."""
    n = _check_n(n)
    return [[int(s) for s in rng.permutation(n)] for _ in range(count)]


# --------------------------------------------------------------------------- seeds


def distinct_seeds(seq: np.random.SeedSequence, count: int) -> list[int]:
    """``count`` distinct seeds in ``[0, 2**31)`` from ``seq``.

    ``seed_k = w_k >> 1`` for the 32-bit words ``w = seq.generate_state(m)``, skipping
    repeats.  ``generate_state`` is prefix-stable, so the first ``k`` seeds of a longer
    draw equal a draw of ``k``.
    """
    m = count
    while True:
        out: list[int] = []
        seen: set[int] = set()
        for w in seq.generate_state(m, dtype=np.uint32):
            v = int(w) >> 1
            if v not in seen:
                seen.add(v)
                out.append(v)
                if len(out) == count:
                    return out
        m += count - len(out) + 16


def _check_seed(seed: Any, *, name: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"{name}: must be an integer >= 0, got {seed!r}")
    return int(seed)


def participant_id(index: int, *, width: int = 2) -> str:
    """``P`` + the 1-based number, zero-padded to ``width`` digits: ``participant_id(2) == 'P03'``."""
    return f"P{index + 1:0{width}d}"


# --------------------------------------------------------------------------- making


def make_schedule(
    loaded_protocol: LoadedProtocol, *, participants: int, seed: Optional[int] = None, design: str = "williams"
) -> Schedule:
    """Counterbalanced orders and trial seeds for ``participants`` participants.

    Parameters
    ----------
    loaded_protocol
        The protocol (its modes, study name, seed and hash).
    participants
        Number of participants, ``1 <= participants <= MAX_PARTICIPANTS``; IDs are
        ``P01..PNN`` (at least 2 digits).
    seed
        Seed of the design's randomisation and of the trial seeds; default the
        protocol's ``study.seed``.
    design
        ``williams`` (default), ``latin`` or ``random`` (module docstring).

    Returns
    -------
    Schedule
        With ``balance_notes`` saying what stays unbalanced when ``participants`` is not
        a multiple of the number of sequences (and, for ``latin``/``random``, what the
        design does not balance).

    Raises
    ------
    InputError
        For a participant count, seed or design out of range.
    """
    p = loaded_protocol.protocol
    if isinstance(participants, bool) or not isinstance(participants, (int, np.integer)) or participants < 1:
        raise InputError(f"participants: must be an integer >= 1, got {participants!r}")
    if participants > MAX_PARTICIPANTS:
        raise InputError(f"participants: must be <= {MAX_PARTICIPANTS}, got {participants}")
    participants = int(participants)
    seed = p.study.seed if seed is None else _check_seed(seed)
    if design not in DESIGNS:
        raise InputError(f"design: must be one of {', '.join(DESIGNS)}, got {design!r}")
    if p.tuning is not None:
        from softnash_study.config.adaptive_schedule import adaptive_schedule

        return adaptive_schedule(loaded_protocol, participants=participants, seed=seed)
    modes = p.mode_names
    n = len(modes)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_KEY_DESIGN,)))

    if design == "random":
        orders = random_orders(n, count=participants, rng=rng)
        labels = list(range(n))
        sequence_numbers = list(range(1, participants + 1))
        n_seq = participants
    else:
        rows = williams_design(n) if design == "williams" else latin_design(n)
        # symbol s of the design stands for mode modes[labels[s]]; the shuffled design's
        # row k is the design's row row_order[k]
        labels = [int(x) for x in rng.permutation(n)]
        row_order = [int(x) for x in rng.permutation(len(rows))]
        n_seq = len(rows)
        orders = [rows[row_order[k % n_seq]] for k in range(participants)]
        sequence_numbers = [row_order[k % n_seq] + 1 for k in range(participants)]

    seeds = distinct_seeds(np.random.SeedSequence(seed, spawn_key=(_KEY_TRIAL_SEEDS,)), participants * n)
    width = max(2, len(str(participants)))
    rows_out = []
    for k in range(participants):
        trials = [ScheduledTrial(modes[labels[s]], seeds[k * n + j]) for j, s in enumerate(orders[k])]
        rows_out.append(ParticipantSchedule(participant_id(k, width=width), sequence_numbers[k], trials))

    schedule = Schedule(
        study=p.study.name,
        protocol_sha256=loaded_protocol.sha256,
        design=design,
        seed=seed,
        modes=list(modes),
        participants=rows_out,
        sequences=n_seq,
        generated_by=f"softnash-study {__version__}",
    )
    schedule.balance_notes = balance_notes(schedule)
    return schedule


def _times(k: int) -> str:
    return "1 time" if k == 1 else f"{k} times"


def balance_notes(schedule: Schedule) -> list[str]:
    """What a schedule leaves unbalanced, one sentence per aspect (empty when fully balanced).

    Counts the orders actually assigned: position balance holds when
    ``position[m, j]`` is the same for every mode ``m`` and position ``j``; carryover
    balance when ``carryover[a, b]`` is the same for every ordered pair ``a != b``.
    """
    modes = schedule.modes
    n = len(modes)
    index = {m: i for i, m in enumerate(modes)}
    orders = [[index[m] for m in p.modes] for p in schedule.participants]
    count = len(orders)
    notes: list[str] = []
    n_seq = schedule.sequences
    if schedule.design == "random":
        notes.append(
            f"random design: {count} independent seeded permutations, not counterbalanced "
            "(the williams design balances positions and carryover)"
        )
    elif n_seq and count % n_seq:
        full, extra = divmod(count, n_seq)
        used_more = sorted({p.sequence for p in schedule.participants[full * n_seq:]})
        lower, upper = full * n_seq, (full + 1) * n_seq
        nearest = f"{lower} or {upper}" if lower else f"{upper}"
        seqs = f"{extra} sequence{'s' if extra != 1 else ''} ({', '.join(map(str, used_more))})"
        if full:
            blocks = f"{full} complete block{'s' if full != 1 else ''} of {n_seq}"
            what = f"{blocks}, {seqs} used once more than the other{'s' if n_seq - extra != 1 else ''}"
        else:
            what = f"no complete block, only {seqs} of the {n_seq} used"
        notes.append(
            f"{count} participants with {n_seq} {schedule.design} sequences: {what}; "
            f"nearest balanced counts: {nearest} participants"
        )
    if n < 2 or count == 0:
        return notes
    pos, carry = balance_counts(orders, n)
    if pos.min() != pos.max():
        j = int(np.argmax(pos.max(axis=0) - pos.min(axis=0)))
        hi, lo = int(np.argmax(pos[:, j])), int(np.argmin(pos[:, j]))
        notes.append(
            f"positions unbalanced: how often a mode is at a given position ranges from {pos.min()} to {pos.max()} "
            f"(e.g. at position {j + 1}: {modes[hi]} {_times(int(pos[hi, j]))}, {modes[lo]} {_times(int(pos[lo, j]))})"
        )
    off = carry[~np.eye(n, dtype=bool)]
    if off.min() != off.max():
        hist = sorted(Counter(off.tolist()).items(), reverse=True)
        parts = ", ".join(f"{c} adjacent {_times(k)}" for k, c in hist)
        notes.append(f"carryover unbalanced: of the {n * (n - 1)} ordered pairs of modes, {parts}")
    return notes


def pilot_schedule(loaded_protocol: LoadedProtocol, participant_id: str) -> ParticipantSchedule:
    """An order for a participant who is in no schedule file (pilots).

    A uniformly random permutation of the protocol's modes and distinct trial seeds,
    both from ``SeedSequence([study.seed, h], spawn_key=(_KEY_PILOT, i))`` with ``h``
    the first 128 bits of ``sha256(participant_id)`` (``i = 0``: order, ``i = 1``: seeds),
    so the same participant ID always gets the same order.  ``sequence`` is 0.
    """
    check_participant_id(participant_id)
    p = loaded_protocol.protocol
    h = int.from_bytes(hashlib.sha256(participant_id.encode("utf-8")).digest()[:16], "big")
    entropy = [p.study.seed, h]
    if p.tuning is not None:  # the adaptive trials, the comparison order by the ID's hash
        from softnash_study.config.tuning import adaptive_order

        modes = adaptive_order(p.tuning, h % 2)
        seeds = distinct_seeds(np.random.SeedSequence(entropy, spawn_key=(_KEY_PILOT, 1)), len(modes))
        return ParticipantSchedule(participant_id, 0, [ScheduledTrial(m, v) for m, v in zip(modes, seeds)])
    order = np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(_KEY_PILOT, 0))).permutation(len(p.modes))
    seeds = distinct_seeds(np.random.SeedSequence(entropy, spawn_key=(_KEY_PILOT, 1)), len(p.modes))
    return ParticipantSchedule(participant_id, 0, [ScheduledTrial(p.modes[int(s)].name, v) for s, v in zip(order, seeds)])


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
        # mkstemp makes 0600; give a normal file's mode
        atomic_write(path, lambda tmp: tmp.write_bytes(data), overwrite=force, mode=0o666 & ~_umask())
    except FileExistsError:
        raise ScheduleError(exists) from None
    except FolderSyncError as exc:
        raise StorageError(f"{path}: schedule written, but {exc.strerror or exc}") from None
    except OSError as exc:
        raise StorageError(f"{path}: cannot write schedule: {exc.strerror or exc}") from None
    return path


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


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
