"""Counterbalanced designs, trial seeds and the schedule they make (:mod:`softnash_study.config.schedule`).

See the package docstring for the designs and the seed streams.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

import numpy as np

from softnash_study import __version__
from softnash_study.config.protocol import LoadedProtocol
from softnash_study.errors import InputError
from softnash_study.ids import check_participant_id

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
