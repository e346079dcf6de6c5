"""`semfuse tune`: the search space, local and Ray studies on two short flights, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
import yaml
from conftest import simulated
from typer.testing import CliRunner

import fusion.tune.objective as objective_module
from fusion.cli import app
from fusion.config import load_config
from fusion.pipeline.replay import FrontendPass, replay
from fusion.tune import (
    DEFAULT_SPACE,
    PENALTY_M,
    Pruning,
    SearchSpace,
    StopAbove,
    TuneOptions,
    TuneResult,
    evaluate_trial,
    format_table,
    frontend_passes,
    load_space,
    score_replay,
    tune_passes,
    write_results,
)
from semantic.errors import ConfigError, InputError, SemfuseError

CFG = load_config(None, ["output.record=false"])
SMALL = {
    "fusion.prior_scale": {"type": "float", "low": 1.0, "high": 10.0, "log": True},
    "fusion.range_sigma": {"type": "float", "low": 0.01, "high": 0.1, "log": True},
    "fusion.robust_loss": {"type": "categorical", "choices": ["huber", "cauchy"]},
}


def space(parameters: dict, **pruning) -> SearchSpace:
    return SearchSpace.model_validate({"parameters": parameters, "pruning": pruning})


def options(search: SearchSpace, trials: int, **kwargs) -> TuneOptions:
    return TuneOptions(search, CFG, trials, **kwargs)


def states(result: TuneResult) -> list[str]:
    return [t.state for t in result.trials]


@pytest.fixture(scope="module")
def pairs(office, tmp_path_factory) -> list[tuple[Path, Path]]:
    """The office flight (8 s) and a second one (6 s, other seed), both against the map."""
    second = simulated(tmp_path_factory.mktemp("tune"), "office", "flight", 6.0, 10.0, seed=3)
    return [(office.flight, office.map), (second, office.map)]


@pytest.fixture(scope="module")
def passes(pairs) -> list[FrontendPass]:
    return frontend_passes(pairs, CFG)


@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        ({"fusion.prior_scale": {"type": "floaty", "low": 1, "high": 2}}, "'float'"),
        ({"fusion.prior_scale": {"type": "float", "low": 5, "high": 1}}, "must be below"),
        ({"fusion.prior_scale": {"type": "float", "low": 0, "high": 1, "log": True}}, "low > 0"),
        ({"fusion.prior_scale": {"type": "float", "low": -1, "high": 2}}, "-1.0 is not valid"),
        ({"frontend.matching.seeds": {"type": "int", "low": 2, "high": 8}}, "only fusion.*"),
        ({"fusion.prior_scal": {"type": "float", "low": 1, "high": 2}}, "unknown fusion setting"),
        ({"fusion.imu": {"type": "float", "low": 1, "high": 2}}, "a section"),
        ({"fusion.gate.relocalize_fixes": {"type": "float", "low": 2, "high": 6}}, "type: int"),
        ({"fusion.robust_loss": {"type": "categorical", "choices": ["x"]}}, "'x' is not valid"),
    ],
)
def test_space_errors_name_the_file_and_key(tmp_path: Path, parameters: dict, message: str):
    path = tmp_path / "space.yaml"
    path.write_text(yaml.safe_dump({"parameters": parameters}))
    with pytest.raises(ConfigError) as err:
        load_space(path)
    (name,) = parameters
    assert str(err.value).startswith(f"{path}: parameters.{name}")
    assert message in err.value.reason


def test_default_space_covers_the_defaults():
    """Every default fusion value lies in the shipped space, so trial 0 is the default config."""
    shipped = load_space(DEFAULT_SPACE)
    assert shipped.baseline(CFG.fusion).keys() == shipped.parameters.keys()


def test_options_are_checked_when_made():
    """Bad options fail before the expensive front-end passes, for tune and tune_passes alike."""
    for trials, rpe_weight in ((0, 1.0), (1, -0.5)):
        with pytest.raises(SemfuseError, match="trials >= 1 and rpe_weight >= 0"):
            options(space(SMALL), trials, rpe_weight=rpe_weight)
    unknown = space({"fusion.prior_scal": {"type": "float", "low": 1, "high": 2}})
    with pytest.raises(ConfigError, match="^search space: parameters.fusion.prior_scal"):
        options(unknown, 1)


def test_importing_tune_does_not_import_ray():
    code = "import sys, fusion.tune; print('ray' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_pruning_thresholds_follow_the_median_rule():
    """The medians a Ray task gets: none before the startup trials, then per step."""
    study = optuna.create_study()
    rule = Pruning(startup_trials=2, warmup_steps=1)
    for value in (1.0, 3.0):
        study.add_trial(
            optuna.trial.create_trial(value=value, intermediate_values={0: value, 1: value})
        )
        if value == 1.0:
            assert rule.thresholds(study, 2) == [None, None]
    assert rule.thresholds(study, 2) == [None, 2.0]  # step 0 is warm-up
    assert Pruning(enabled=False).thresholds(study, 2) == [None, None]
    stop = StopAbove([None, 2.0])
    assert not stop(0, [9.0]) and stop(1, [9.0, 5.0]) and not stop(1, [1.5, 5.0])


@pytest.mark.slow
def test_local_run_is_reproducible_and_its_best_config_replays(passes, tmp_path: Path):
    search = space(SMALL)
    first = tune_passes(passes, options(search, 6, seed=5))
    again = tune_passes(passes, options(search, 6, seed=5))
    assert [(t.params, t.objective, t.state) for t in first.trials] == [
        (t.params, t.objective, t.state) for t in again.trials
    ]
    assert first.trials[0].params == search.baseline(CFG.fusion)  # trial 0: the given config
    assert set(states(first)) <= {"COMPLETE", "PRUNED"}
    best = first.best
    assert best is not None
    assert best.objective == min(t.objective for t in first.trials if t.state == "COMPLETE")
    assert best.objective < 0.1 and len(best.scores) == 2

    written = write_results(first, tmp_path)
    assert [p.name for p in written] == ["trials.txt", "trials.json", "best.yaml"]
    assert json.loads((tmp_path / "trials.json").read_text())["best_trial"] == best.number
    loaded = load_config(tmp_path / "best.yaml")
    assert loaded == first.best_config
    assert loaded.fusion == search.fusion_config(best.params, CFG.fusion)
    scores = [score_replay(p.name, replay(p, loaded.fusion), 1.0) for p in passes]
    assert sum(s.objective for s in scores) / 2 == pytest.approx(best.objective, rel=1e-9)

    # onto a full disk: the file named, the results before kept whole
    import errno

    before = {p.name: p.read_bytes() for p in written}

    def no_space(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.MonkeyPatch.context() as m:
        m.setattr(Path, "write_text", no_space)
        with pytest.raises(InputError, match="trials.txt: could not be written \\(No space"):
            write_results(first, tmp_path)
    assert {p.name: p.read_bytes() for p in written} == before


@pytest.mark.slow
def test_a_clearly_bad_trial_is_pruned_after_its_first_sequence(passes):
    """A prior scale of 1000 all but ignores the fixes: pruned once the default has completed."""
    bad = space(
        {"fusion.prior_scale": {"type": "categorical", "choices": [3.0, 1000.0]}},
        startup_trials=1,
    )
    result = tune_passes(passes, options(bad, 8, seed=0))
    by_value = {
        v: [t for t in result.trials if t.params["fusion.prior_scale"] == v] for v in (3.0, 1000.0)
    }
    assert by_value[1000.0], "the seed should sample the bad value"
    assert all(t.state == "PRUNED" and len(t.scores) == 1 for t in by_value[1000.0])
    assert all(t.state == "COMPLETE" for t in by_value[3.0])
    assert result.best is not None and result.best.params["fusion.prior_scale"] == 3.0


@pytest.mark.slow
def test_a_trial_that_never_initialises_is_penalised(passes):
    never = space(
        {"fusion.init.fixes": {"type": "categorical", "choices": [3, 1000]}}, enabled=False
    )
    result = tune_passes(passes, options(never, 4, seed=1))
    stuck = [t for t in result.trials if t.params["fusion.init.fixes"] == 1000]
    assert stuck, "the seed should sample the value that never initialises"
    for t in stuck:
        assert t.state == "COMPLETE" and t.objective == PENALTY_M and t.ate is None
        assert "did not initialise" in t.note
    assert result.best is not None and result.best.params["fusion.init.fixes"] == 3


@pytest.mark.slow
def test_a_study_whose_every_trial_is_a_penalty_has_no_best(passes):
    """Trials that complete but score nothing (every sequence penalised) give no best: a best
    of 100 m would be written as a configuration to use."""
    never = space({"fusion.init.fixes": {"type": "categorical", "choices": [1000]}}, enabled=False)
    result = tune_passes(passes, options(never, 2))
    assert states(result) == ["COMPLETE", "COMPLETE"]
    assert result.best is None and result.best_config is None


def test_a_storage_that_cannot_be_opened_is_one_error_naming_it():
    search = space({"fusion.prior_scale": {"type": "float", "low": 1.0, "high": 2.0}})
    stub = [object()]  # never reached: the storage fails first
    with pytest.raises(ConfigError, match="storage: cannot open sqlite:////proc/x.db") as info:
        tune_passes(stub, options(search, 1, storage="sqlite:////proc/x.db"))  # type: ignore[arg-type]
    assert "\n" not in str(info.value)


@pytest.mark.slow
def test_a_failing_trial_is_recorded_and_the_study_goes_on(passes, monkeypatch):
    def flaky(run: FrontendPass, fusion):
        if fusion.robust_loss == "huber":
            raise RuntimeError("diverged")
        return replay(run, fusion)

    monkeypatch.setattr(objective_module, "replay", flaky)
    result = tune_passes(passes, options(space(SMALL, enabled=False), 6, seed=5))
    failed = [t for t in result.trials if t.state == "FAIL"]
    assert failed and len(failed) < len(result.trials)
    assert all(t.params["fusion.robust_loss"] == "huber" for t in failed)
    assert all(t.error == "RuntimeError: diverged" for t in failed)
    assert "RuntimeError: diverged" in format_table(result)


@pytest.mark.slow
def test_cli_end_to_end(pairs, tmp_path: Path):
    (first, map_path), (second, _) = pairs
    space_file = tmp_path / "space.yaml"
    space_file.write_text(yaml.safe_dump({"parameters": SMALL}))
    out = tmp_path / "tune"
    args = ["tune", f"{first}:{map_path}", str(second), "--map", str(map_path)]
    args += ["--space", str(space_file), "--trials", "3", "-o", str(out)]
    result = CliRunner().invoke(app, [*args, "--set", "output.record=false"])
    assert result.exit_code == 0, result.output
    assert "best trial " in result.output
    assert {p.name for p in out.iterdir()} == {"trials.txt", "trials.json", "best.yaml"}
    assert "prior_scale" in (out / "trials.txt").read_text()
    assert len(json.loads((out / "trials.json").read_text())["trials"]) == 3
    assert load_config(out / "best.yaml").output.record is False  # the full config, --set kept


@pytest.mark.slow
def test_cli_errors_are_one_line(pairs, tmp_path: Path):
    (first, map_path), _ = pairs
    bad = tmp_path / "space.yaml"
    bad.write_text(
        yaml.safe_dump(
            {
                "parameters": {
                    "frontend.pose.ransac_iterations": {"type": "int", "low": 50, "high": 400}
                }
            }
        )
    )
    for args in (["--space", str(bad), f"{first}:{map_path}"], [str(first)]):
        result = CliRunner().invoke(app, ["tune", *args, "--trials", "1"])
        assert result.exit_code == 1
        assert result.output.startswith("error: ") and result.output.count("\n") == 1


@pytest.mark.slow
def test_ray_runs_one_trial_per_task(passes):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install semfuse[ray])")
    search = space(SMALL)
    baseline = evaluate_trial(
        passes,
        search.fusion_config(search.baseline(CFG.fusion), CFG.fusion),
        1.0,
        lambda step, running: False,
    )
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        result = tune_passes(passes, options(search, 4, seed=5, ray_address="auto"))
        assert ray.is_initialized()  # a connection made by the caller is left open
    finally:
        ray.shutdown()
    assert [t.number for t in result.trials] == [0, 1, 2, 3]
    assert set(states(result)) <= {"COMPLETE", "PRUNED"}
    assert all(len(t.scores) == 2 for t in result.trials if t.state == "COMPLETE")
    # the same replay in a worker process as here
    assert result.trials[0].objective == pytest.approx(baseline.running_means[-1], rel=1e-9)
    assert result.best is not None and result.best_config is not None


def test_sequence_arguments_split_at_the_last_colon_unless_they_are_a_folder(tmp_path: Path):
    from fusion.tune.sequences import sequence_pairs

    odd = tmp_path / "se:q"
    odd.mkdir()
    m = tmp_path / "m.npz"
    assert sequence_pairs([str(odd)], m) == [(odd, m)]
    assert sequence_pairs([f"{odd}:{m}"], None) == [(odd, m)]
    assert sequence_pairs(["a:b.npz"], m) == [(Path("a"), Path("b.npz"))]
