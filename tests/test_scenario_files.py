"""User-defined scenarios on the command line (``--scenario-file``): refused before anything runs when bad, run
beside the presets by the benchmark (v0 and v1) and the calibration, named by their file's ``"name"``, recorded
in the results, and a resume refused once a file has changed.

The runs use the short task (``--layers 1 --edges 1``) and episodes of three repetitions.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import winding_env  # noqa: F401  (registers the ids)
from agents.benchmark.runner import benchmark_config, prepare_dir
from agents.cli import benchmark as bench
from agents.cli import landscape
from winding_env.scenarios import Scenario

TINY = ["--layers", "1", "--edges", "1", "--seeds", "0"]
BENCH = [*TINY, "--episode-length", "2", "--tuners", "fixed-identity", "--executor", "serial"]

#: A heavier nozzle fitted after the first part: 1 kg at repetition 0, 4 kg from repetition 1 on.
STEP = {"name": "payload-step", "description": "a 4 kg nozzle from repetition 1", "episode_length": 2,
        "changes": [{"kind": "step", "at": 1, "set": {"payload_mass": 4.0}}]}


def _write(path: Path, data: object) -> str:
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


#: Bad files and what the error says of each (beside the file's path).
BAD: dict[str, tuple[object, str]] = {
    "missing": (None, "cannot read it"),
    "not-json": ('{"name": "x",', "not a JSON file"),
    "bad-field": ({"name": "x", "changes": [{"kind": "step", "at": 1, "set": {"payload_mas": 4.0}}]},
                  "unknown condition field 'payload_mas'"),
    "bad-kind": ({"name": "x", "changes": [{"kind": "drfit", "field": "payload_mass"}]}, "unknown change kind"),
    "no-name": ({"changes": []}, 'with a "name"'),
    "path-name": ({"name": "my cell/2"}, "must be letters, digits"),
    "a-preset": ({"name": "wear"}, "the name 'wear' is a preset's"),
    "past-limits": ({"name": "x", "changes": [{"kind": "step", "at": 1, "add": {"payload_mass": 20.0}}]},
                    "scenario 'x', repetition 1: payload_mass must lie in"),
    "never-happens": ({"name": "x", "episode_length": 5, "changes": [{"kind": "step", "at": 50,
                                                                      "set": {"payload_mass": 4.0}}]},
                      "can never happen"),
}


def _refused(command: str, argv: list[str]) -> object:
    """The exit code of ``benchmark`` or ``landscape --calibrate`` given ``argv`` (it must exit)."""
    with pytest.raises(SystemExit) as err:
        if command == "benchmark":
            bench.main([*BENCH, *argv])
        else:
            landscape.main([*TINY, "--calibrate", "--x", "3", *argv])
    return err.value.code


@pytest.mark.parametrize("command", ["benchmark", "calibrate"])
@pytest.mark.parametrize("bad", list(BAD))
def test_a_bad_scenario_file_is_refused_before_anything_runs(command, bad, tmp_path, capsys):
    content, says = BAD[bad]
    path = str(tmp_path / f"{bad}.json") if content is None else _write(tmp_path / f"{bad}.json", content)
    good = _write(tmp_path / "good.json", STEP)
    out = tmp_path / "out"
    argv = ["--scenario-file", good, path, "--out", str(out)]
    assert _refused(command, argv) == 2
    message = capsys.readouterr().err
    assert f"argument --scenario-file: {path}: " in message and says in message
    assert not out.exists()  # nothing planned, simulated or written


@pytest.mark.parametrize("command", ["benchmark", "calibrate"])
def test_two_files_naming_one_scenario_are_refused(command, tmp_path, capsys):
    a, b = _write(tmp_path / "a.json", STEP), _write(tmp_path / "b.json", {**STEP, "changes": []})
    argv = ["--scenario-file", a, "--scenario-file", b, "--out", str(tmp_path / "out")]
    assert _refused(command, argv) == 2
    assert f"{a} and {b} both name their scenario 'payload-step'" in capsys.readouterr().err


def test_the_benchmark_needs_a_scenario_and_the_plain_landscape_takes_no_scenario_file(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        bench.main([*BENCH, "--scenarios", "--out", str(tmp_path / "out")])
    assert err.value.code == 2 and "no scenario to run" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        landscape.main([*TINY, "--x", "3", "--scenario-file", _write(tmp_path / "s.json", STEP)])
    assert err.value.code == 2 and "needs --calibrate" in capsys.readouterr().err


@pytest.mark.parametrize("env_id", ["TetraWinding-v0", "TetraWinding-v1"])
def test_a_benchmark_on_a_scenario_file_end_to_end(env_id, tmp_path):
    out = tmp_path / "bench"
    path = _write(tmp_path / "step.json", STEP)
    argv = [*BENCH, "--env", env_id, "--scenarios", "nominal", "--scenario-file", path, "--out", str(out)]
    assert bench.main(argv) == 0
    data = json.loads((out / "benchmark.json").read_text())
    assert data["config"]["scenarios"] == ["nominal", "payload-step"]
    definition = Scenario.from_dict(STEP).to_dict()
    assert data["config"]["scenario_definitions"] == {"payload-step": definition}  # what a reader needs
    assert json.loads((out / "run.json").read_text())["scenario_definitions"] == {"payload-step": definition}
    nominal, step = data["episodes"]
    assert (nominal["scenario"], step["scenario"]) == ("nominal", "payload-step")
    # the repetitions follow the file's schedule: the heavier nozzle from repetition 1, an abrupt change there
    assert [ev["info"]["conditions"]["payload_mass"] for ev in step["evaluations"]] == [1.0, 4.0, 4.0]
    assert [ev["info"]["conditions"]["payload_mass"] for ev in nominal["evaluations"]] == [1.0, 1.0, 1.0]
    assert step["metrics"]["changes"] == [2]  # evaluation 2 is repetition 1
    assert "| payload-step | fixed-identity |" in (out / "table.md").read_text()
    assert "| tuner | nominal | payload-step | mean | offline reps |" in (out / "table.md").read_text()
    assert (out / "benchmark_payload-step.png").stat().st_size > 10_000
    assert (out / "yield_intervals.png").stat().st_size > 10_000  # across the scenarios, the file's named
    assert (out / "scrap_intervals.png").stat().st_size > 10_000
    assert (out / "episodes" / "fixed-identity__payload-step__s0.jsonl").is_file()
    assert "fixed-identity,payload-step,0," in (out / "repetitions.csv").read_text()
    # the same file resumes the finished run (replayed, nothing simulated again; its figures drawn above)
    assert bench.main([*argv[:-2], "--no-figures", "--resume", str(out)]) == 0


def test_a_resume_whose_scenario_file_changed_is_refused(tmp_path, capsys):
    out = tmp_path / "bench"
    config = benchmark_config(tuners=["fixed-identity"], scenarios=[STEP], seeds=[0], episode_length=2, layers=1,
                              edges=1)
    prepare_dir(out, config)  # a run begun with the file as it was (killed before any episode ran)
    changed = {**STEP, "changes": [{"kind": "step", "at": 1, "set": {"payload_mass": 5.0}}]}
    path = _write(tmp_path / "step.json", changed)
    with pytest.raises(SystemExit) as err:
        bench.main([*BENCH, "--scenarios", "--scenario-file", path, "--resume", str(out)])
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert "differs in scenario_definitions" in message and "scenario payload-step is not defined as when the run " \
        "began" in message
    assert not (out / "episodes").exists()


def test_a_calibration_with_a_scenario_file(tmp_path):
    out = tmp_path / "cal"
    path = _write(tmp_path / "step.json", STEP)
    assert landscape.main([*TINY, "--calibrate", "--scenarios", "--scenario-file", path, "--x", "3",
                           "--out", str(out)]) == 0
    data = json.loads((out / "landscape.json").read_text())
    assert data["scenario"] == ["nominal", "payload-step"]
    assert data["scenario_definitions"] == {"payload-step": Scenario.from_dict(STEP).to_dict()}
    step = [row for row in data["rows"] if row["scenario"] == "payload-step"]
    assert [(r["repetition"], r["conditions"]["payload_mass"]) for r in step] == [(0, 1.0), (1, 4.0), (2, 4.0)]
    assert set(data["calibration"]["table"]) == {"nominal", "payload-step"}
    assert "| payload-step |" in (out / "calibration.md").read_text()
