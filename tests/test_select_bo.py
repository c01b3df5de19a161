"""The selection study of the adaptive BO tuners' hyper-parameters (agents.benchmark.hyper, scripts/select_bo.py)."""

from __future__ import annotations

import json
from typing import Any

import pytest

pytest.importorskip("botorch")

from agents.benchmark.hyper import (  # noqa: E402
    DEFAULT_CANDIDATES,
    SelectionConfig,
    choose,
    config_label,
    normalise,
    run_selection,
    score_rows,
)
from agents.benchmark.metrics import episode_metrics  # noqa: E402
from agents.benchmark.protocol import EpisodeJob, adaptive_config, make_tuner  # noqa: E402
from agents.bo.adaptive import ETConfig, SafeConfig, TVConfig  # noqa: E402
from agents.cli.select_bo import build_parser, candidate  # noqa: E402
from agents.cli.select_bo import main as select_main  # noqa: E402

TINY = {"layers": 1, "edges": 1}


def _ev(met: bool, worst: float) -> dict[str, Any]:
    """An evaluation dict of one repetition: e all at ``worst`` (<= 0 met)."""
    return {"e": [worst] * 6, "targets_met": met, "kpi": {"control_effort": 1.0}, "purpose": "x", "info": {}}


def _episodes(variant: str, config: dict[str, Any], met: int, scrap: int, study: SelectionConfig
              ) -> list[dict[str, Any]]:
    """Episodes of one candidate in which ``met`` of each episode's repetitions meet the spec, ``scrap`` are scrap."""
    n = study.episode_length + 1
    evs = [_ev(True, -0.5)] * met + [_ev(False, 2.0)] * scrap + [_ev(False, 0.5)] * (n - met - scrap)
    return [{"variant": variant, "config": dict(config), "scenario": sc, "seed": seed, "metrics": episode_metrics(evs)}
            for sc in study.scenarios for seed in study.seeds]


def _study(**kw: Any) -> SelectionConfig:
    base: dict[str, Any] = {"env_id": "TetraWinding-v1", "env_kwargs": dict(TINY), "scenarios": ("nominal", "wear"),
                            "seeds": (1000, 1001), "episode_length": 20, "offline_budget": 3,
                            "candidates": {"bo-tv": ({"eps": 0.01}, {"eps": 0.1}, {"eps": 0.3})}}
    return SelectionConfig(**{**base, **kw})


def test_the_study_picks_the_clearly_better_config_and_ties_go_to_lower_scrap():
    study = _study()
    episodes = (_episodes("bo-tv", {"eps": 0.01}, 8, 0, study) + _episodes("bo-tv", {"eps": 0.1}, 15, 0, study)
                + _episodes("bo-tv", {"eps": 0.3}, 15, 3, study))
    rows = score_rows(episodes, study)
    assert [r["label"] for r in rows] == ["bo-tv[eps=0.01]", "bo-tv[eps=0.1]", "bo-tv[eps=0.3]"]
    assert rows[0]["yield"] == pytest.approx(8 / 21) and rows[1]["yield"] == pytest.approx(15 / 21)
    assert rows[2]["scrap"] == pytest.approx(3 / 21) and [r["is_default"] for r in rows] == [False, True, False]
    choice = choose(rows, study.repetitions)["bo-tv"]
    assert choice["best"] == choice["chosen"] == "bo-tv[eps=0.1]"  # same yield as eps=0.3, less scrap
    # a clearly better non-default config wins
    episodes = (_episodes("bo-tv", {"eps": 0.01}, 20, 0, study) + _episodes("bo-tv", {"eps": 0.1}, 10, 0, study)
                + _episodes("bo-tv", {"eps": 0.3}, 5, 0, study))
    choice = choose(score_rows(episodes, study), study.repetitions)["bo-tv"]
    assert choice == {"best": "bo-tv[eps=0.01]", "chosen": "bo-tv[eps=0.01]", "config": {"eps": 0.01},
                      "kept_default": False, "margin_repetitions": pytest.approx(10 * 4)}


def test_the_default_stays_when_the_best_beats_it_by_one_repetition_at_most():
    study = _study(scenarios=("nominal",), seeds=(1000,),  # 21 repetitions per config
                   candidates={"bo-tv": ({"eps": 0.01}, {"eps": 0.1})})
    rows = score_rows(_episodes("bo-tv", {"eps": 0.01}, 11, 0, study)
                      + _episodes("bo-tv", {"eps": 0.1}, 10, 0, study), study)
    choice = choose(rows, study.repetitions)["bo-tv"]
    assert choice["best"] == "bo-tv[eps=0.01]" and choice["chosen"] == "bo-tv[eps=0.1]" and choice["kept_default"]
    rows = score_rows(_episodes("bo-tv", {"eps": 0.01}, 12, 0, study)
                      + _episodes("bo-tv", {"eps": 0.1}, 10, 0, study), study)
    assert choose(rows, study.repetitions)["bo-tv"]["chosen"] == "bo-tv[eps=0.01]"


@pytest.mark.parametrize("seeds", [(999, 1000), (0,), (1000, 1000), ()])
def test_the_study_refuses_held_out_or_repeated_seeds(seeds):
    with pytest.raises(ValueError, match="training seeds|repeat|at least one"):
        _study(seeds=seeds)


def test_the_study_refuses_a_held_out_seed_naming_the_rule():
    with pytest.raises(ValueError, match=r"training seeds \(>= 1000\) only.*\[4\]"):
        _study(seeds=(1000, 4))


@pytest.mark.parametrize("candidates, match", [
    ({"bo-online": ({},)}, "unknown variant"),
    ({"bo-tv": ({"epsilon": 0.3},)}, "unknown config field"),
    ({"bo-tv": ({"eps": 2.0},)}, "eps must be"),
    ({"bo-tv": ({"eps": 0.3}, {"eps": 0.3})}, "twice"),
    ({"bo-tv": ()}, "no candidate"),
])
def test_the_study_refuses_bad_candidates(candidates, match):
    with pytest.raises(ValueError, match=match):
        _study(candidates=candidates)


def test_make_tuner_takes_a_config_only_for_the_adaptive_bo_tuners():
    warm = {"weights": {"Q": [1.0] * 3, "R": [1.0] * 6}, "evaluations": []}
    assert make_tuner("bo-tv", warm, {"eps": 0.2}).config == TVConfig(eps=0.2)
    assert make_tuner("bo-et", warm, {"threshold": 2.0}).config == ETConfig(threshold=2.0)
    assert make_tuner("bo-safe", warm, {"safety_beta": 9.0}).config == SafeConfig(safety_beta=9.0)
    assert make_tuner("bo-safe", warm).config == SafeConfig()  # the benchmark's default path: untouched
    with pytest.raises(ValueError, match="takes no config"):
        make_tuner("fixed-identity", None, {"eps": 0.2})
    assert adaptive_config("bo-tv", {}) == TVConfig()


def test_an_episode_job_records_its_config_in_the_header_only_when_given(tmp_path):
    job = EpisodeJob(tuner="bo-tv", scenario="wear", seed=1000, env_kwargs=TINY, budget=3,
                     log_path=str(tmp_path / "a.jsonl"))
    assert "config" not in job.header  # the benchmark's logs resume as before
    configured = EpisodeJob(tuner="bo-tv", scenario="wear", seed=1000, env_kwargs=TINY, budget=3,
                            log_path=str(tmp_path / "b.jsonl"), config={"eps": 0.3})
    assert configured.header["config"] == {"eps": 0.3}


def test_the_command_line_parses_candidates_and_refuses_held_out_seeds(capsys):
    assert candidate("bo-et:threshold=2,patience=2") == ("bo-et", {"threshold": 2, "patience": 2})
    assert candidate("bo-safe:") == ("bo-safe", {})
    # an integer typed for a float field is that float: one config, one label and one log name
    assert normalise("bo-et", {"threshold": 2, "patience": 2}) == {"threshold": 2.0, "patience": 2}
    assert isinstance(normalise("bo-et", {"threshold": 2})["threshold"], float)
    with pytest.raises(ValueError, match="unknown config field"):
        normalise("bo-safe", {"beta_safe": 1})
    with pytest.raises(SystemExit) as exc:
        select_main(["--seeds", "1000", "--candidate", "bo-tv:epsilon=0.3"])
    assert exc.value.code == 2 and "unknown config field" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        select_main(["--env", "TetraWinding-v1", "--layers", "1", "--seeds", "3", "1000"])
    assert exc.value.code == 2 and "training seeds (>= 1000) only" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--candidate", "ilc:gain=1"])
    assert set(DEFAULT_CANDIDATES) == {"bo-tv", "bo-et", "bo-safe"}
    assert {"eps": TVConfig().eps} in DEFAULT_CANDIDATES["bo-tv"]  # the study brackets the current defaults
    assert {"safety_beta": SafeConfig().safety_beta} in DEFAULT_CANDIDATES["bo-safe"]


def test_the_study_runs_on_a_tiny_real_task_and_writes_its_files(tmp_path):
    from winding_env.parallel import make_executor

    study = _study(env_kwargs=dict(TINY), scenarios=("wear",), seeds=(1000,), episode_length=1,
                   candidates={"bo-tv": ({"eps": 0.03}, {"eps": 0.5}), "bo-safe": ({},)})
    lines: list[str] = []
    with make_executor("serial") as executor:
        data = run_selection(study, executor, tmp_path, echo=lines.append)
    saved = json.loads((tmp_path / "selection.json").read_text())
    assert saved["config"]["seeds"] == [1000] and saved["config"]["offline_budget"] == 3
    assert saved["offline_repetitions"] == 13 + 3  # the nominal-best sweep and offline tied BO
    assert [r["label"] for r in saved["rows"]] == ["bo-tv[eps=0.03]", "bo-tv[eps=0.5]", "bo-safe[default]"]
    assert all(r["episodes"] == 1 for r in saved["rows"])
    assert len(saved["episodes"]) == 3 and all(ep["metrics"]["evaluations"] == 2 for ep in saved["episodes"])
    assert set(saved["choice"]) == {"bo-tv", "bo-safe"} and saved["choice"]["bo-safe"]["chosen"] == "bo-safe[default]"
    best = max(saved["rows"][:2], key=lambda r: (r["yield"], -r["scrap"]))
    assert saved["choice"]["bo-tv"]["best"] == best["label"]
    table = (tmp_path / "selection.md").read_text()
    assert "| bo-tv[eps=0.5] |" in table and "training seeds 1000" in table and table in "\n".join(lines)
    assert data["choice"] == saved["choice"]
    assert len(list((tmp_path / "episodes").glob("*.jsonl"))) == 3
    assert config_label("bo-et", {"threshold": 2.0, "patience": 2}) == "bo-et[patience=2,threshold=2]"
