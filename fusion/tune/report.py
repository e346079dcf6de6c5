"""What a study gave: its trials as records, the best configuration, and the files written."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState

from fusion.config import Config
from fusion.tune.objective import PENALTY_M, SequenceScore
from fusion.tune.options import TuneOptions
from semantic.config import dump_yaml
from semantic.errors import SemfuseError
from semantic.io.textfile import write_text_atomic


@dataclass
class TrialRecord:
    """One row of the results table."""

    number: int
    state: str  # COMPLETE, PRUNED, FAIL (RUNNING for a trial left over in a storage)
    params: dict[str, Any]
    objective: float | None  # of a pruned trial: the running mean where it stopped (m)
    scores: list[SequenceScore]
    error: str | None

    @classmethod
    def from_trial(cls, trial: FrozenTrial) -> TrialRecord:
        """The record of a trial as the study keeps it (scores in its user attributes)."""
        done = trial.state in (TrialState.COMPLETE, TrialState.PRUNED)
        return cls(
            trial.number,
            trial.state.name,
            dict(trial.params),
            trial.value if done else None,
            [SequenceScore(**s) for s in trial.user_attrs.get("sequences", [])],
            trial.user_attrs.get("error"),
        )

    @property
    def ate(self) -> float | None:
        """Mean ATE RMSE over the sequences evaluated without penalty (m)."""
        return _mean([s.ate for s in self.scores])

    @property
    def rpe(self) -> float | None:
        """Mean RPE(1 s) RMSE over the sequences evaluated without penalty (m)."""
        return _mean([s.rpe for s in self.scores])

    @property
    def note(self) -> str:
        notes = [f"{s.sequence}: {s.note}" for s in self.scores if s.note]
        return "; ".join([self.error] if self.error else notes)

    def summary(self) -> str:
        return (
            f"trial {self.number}: objective {_cell(self.objective)} m "
            f"(ATE {_cell(self.ate)} m, RPE {_cell(self.rpe)} m)"
        )

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "ate": self.ate, "rpe": self.rpe}


def _mean(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None


@dataclass
class TuneResult:
    """The study, its table and the best configuration (None when no trial completed with a
    scored sequence)."""

    study: optuna.Study
    trials: list[TrialRecord]
    best: TrialRecord | None
    best_config: Config | None
    sequences: list[str]
    rpe_weight: float

    @classmethod
    def from_study(
        cls, study: optuna.Study, options: TuneOptions, sequences: list[str]
    ) -> TuneResult:
        """Every trial of the study; the best completed one applied to ``options.config``."""
        records = [TrialRecord.from_trial(t) for t in study.get_trials(deepcopy=False)]
        # a trial whose every sequence was a penalty scored nothing: it is no best
        scored = [r for r in records if r.state == "COMPLETE" and r.ate is not None]
        best = min(
            scored, key=lambda r: math.inf if r.objective is None else r.objective, default=None
        )
        best_config = None
        if best is not None:
            cfg = options.config
            fusion = options.space.fusion_config(best.params, cfg.fusion)
            best_config = cfg.model_copy(update={"fusion": fusion})
        return cls(study, records, best, best_config, sequences, options.rpe_weight)

    def to_json(self) -> dict[str, Any]:
        return {
            "objective": "mean over sequences of ATE RMSE + rpe_weight * RPE(1 s) RMSE (m)",
            "rpe_weight": self.rpe_weight,
            "penalty_m": PENALTY_M,
            "sequences": self.sequences,
            "best_trial": self.best.number if self.best else None,
            "trials": [t.to_json() for t in self.trials],
        }


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def format_table(result: TuneResult) -> str:
    """The trials as a plain-text table, the best marked with ``*``; objectives in metres."""
    names = list(dict.fromkeys(n for t in result.trials for n in t.params))
    header = ["trial", "state", "objective", "ATE [m]", "RPE [m]", "seqs"]
    header += [n.removeprefix("fusion.") for n in names] + ["note"]
    rows = []
    for t in result.trials:
        mark = "*" if result.best is not None and t.number == result.best.number else " "
        rows.append(
            [f"{mark}{t.number}", t.state, _cell(t.objective), _cell(t.ate), _cell(t.rpe)]
            + [f"{len(t.scores)}/{len(result.sequences)}"]
            + [_cell(t.params.get(n)) for n in names]
            + [t.note]
        )
    cells = [header, *rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(header) - 1)]  # note: ragged
    return "\n".join(
        ("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=False)) + "  " + r[-1]).rstrip()
        for r in cells
    )


def best_config_text(result: TuneResult) -> str:
    """The best configuration as a full, commented YAML config for ``--config``."""
    if result.best is None or result.best_config is None:
        raise SemfuseError("no trial completed: no best configuration")
    best = result.best
    tuned = "".join(f"#   {k}: {v!r}\n" for k, v in best.params.items())
    header = (
        f"# semfuse tune: best of {len(result.trials)} trials (trial {best.number}), objective "
        f"{best.objective:.6g} m\n"
        f"# = mean over {', '.join(result.sequences)} of ATE RMSE + {result.rpe_weight:g} * "
        "RPE(1 s) RMSE\n"
        f"# tuned settings:\n{tuned}"
    )
    return header + dump_yaml(result.best_config)


def write_results(result: TuneResult, out_dir: Path) -> list[Path]:
    """Write trials.txt (table), trials.json and, when a trial completed, best.yaml."""
    out_dir.mkdir(parents=True, exist_ok=True)
    table = out_dir / "trials.txt"
    write_text_atomic(table, format_table(result) + "\n")
    data = out_dir / "trials.json"
    write_text_atomic(data, json.dumps(result.to_json(), indent=2) + "\n")
    written = [table, data]
    if result.best is not None:
        best = out_dir / "best.yaml"
        write_text_atomic(best, best_config_text(result))
        written.append(best)
    return written
