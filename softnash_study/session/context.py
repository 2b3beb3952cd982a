"""What a running session knows: the options, the protocol, the participant's file and
plan, the device and display, and the questionnaires (one object passed to the steps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from softnash_study.config.protocol import LoadedProtocol
from softnash_study.session.summary import TrialSummary
from softnash_study.session.ui import SessionUI


@dataclass
class SessionResult:
    path: Path
    participant: str
    trials: list[TrialSummary] = field(default_factory=list)
    finished: bool = False
    dry_run: bool = False


@dataclass
class Session:
    """The state shared by the steps of one run of ``softnash run``."""

    ui: SessionUI
    stop: Any  # servo.trial.StopFlag
    loaded: LoadedProtocol
    pid: str
    path: Path
    backend: str
    hardware: bool
    simulated: bool
    realtime: bool
    interactive: bool
    questionnaires: list
    answers: Any  # ScriptedAnswers or None
    planned: list[tuple[str, int]]
    meta: dict[str, Any]  # /schedule attributes of a new file
    result: SessionResult
    rescue_dir: Optional[Path] = None
    gains: Any = None
    device: Any = None
    display: Any = None
    info: Any = None  # the open device's DeviceInfo
    streams: Any = None  # the session's SessionStreams (LSL, or a do-nothing stand-in)
    participant_info: Any = None  # storage.ParticipantInfo of a new session's form (stored with the file)
    optimiser: Any = None  # session.adaptive.Optimiser of an adaptive session (started before the device opens)
    grid_gains: Any = None  # adaptive on hardware: {tau: ModeGains} of the tuning grid, computed before the device opens

    @property
    def p(self):
        return self.loaded.protocol

    @property
    def qnames(self) -> list[str]:
        return [q.name for q in self.questionnaires]

    def key(self, index: int) -> str:
        return f"{index:02d}_{self.planned[index - 1][0]}"

    def practice_plan(self) -> list[tuple[str, int, float]]:
        """The familiarization's practice trials ``(mode, seed, duration_s)``, ``first_scheduled`` resolved."""
        from softnash_study.config.procedure import practice_plan

        plan = practice_plan(self.p.familiarization, study_seed=self.p.study.seed, participant=self.pid,
                             first_mode=self.planned[0][0])
        return [(t.mode, t.seed, t.duration_s) for t in plan]

    def state(self):
        """The participant's :class:`~softnash_study.storage.SessionState`, or None before the file exists."""
        from softnash_study import storage

        return storage.session_state(self.path, questionnaire_names=self.qnames) if self.path.exists() else None

    def ensure_file(self) -> None:
        """Create the participant file when something first has to be stored (a practice trial
        or a trial starting, an event), with the open device's provenance, the familiarization's
        plan (/practice) and the information form's answers (/participant): a session quit
        before that leaves no file, so nothing ties the participant to a backend yet."""
        from softnash_study import storage
        from softnash_study.session.haptic import provenance

        if self.path.exists():
            return
        device = provenance(self.backend, self.info) if self.info is not None else {"backend": self.backend}
        storage.create_participant_file(self.path, participant=self.pid, loaded_protocol=self.loaded,
                                        schedule_trials=self.planned, schedule_meta=self.meta,
                                        simulated=self.simulated, device=device, attrs={"blind": bool(self.ui.blind)},
                                        practice_plan=self.practice_plan(), participant_info=self.participant_info)
        self.ui.experimenter(f"new session {self.pid}: {self.path}")
