"""haco_bench.eval.reproduce (benchmarks/reproduce_rows.py): a rerun of a result's
episodes, compared row by row."""

import json

from haco_bench.eval import evaluate, reproduce
from haco_bench.eval.metrics import summarize


def test_a_rerun_matches_its_file_and_a_changed_row_is_named(tmp_path, capsys):
    path = tmp_path / "r.json"
    evaluate("random", "UnscrewCap-v0", episodes=2, workers=1, out=path, progress=False)
    assert reproduce.main([str(path), "--episodes", "2", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "2/2 rows bit-identical" in out and out.startswith("file: ")
    result = json.loads(path.read_text())
    task = result["tasks"]["HACo/UnscrewCap-v0"]
    row = task["episodes"][1]
    row["steps"] += 1
    task["summary"] = summarize(task["episodes"])  # a consistent file: only the row differs
    path.write_text(json.dumps(result))
    assert reproduce.main([str(path), "--episodes", "2", "--workers", "1"]) == 1
    out = capsys.readouterr().out
    assert f"seed {row['seed']}: differs: steps {row['steps']} -> {row['steps'] - 1}" in out
    assert "1/2 rows bit-identical" in out
    path.write_text('{"schema": "x"')  # a cut file: one line, nothing run
    assert reproduce.main([str(path)]) == 2
    assert "not a readable JSON file" in capsys.readouterr().err


def test_against_compares_two_files_and_keeps_sensor_settings(tmp_path, capsys, monkeypatch):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for path in (a, b):
        evaluate("random", "UnscrewCap-v0", episodes=1, workers=1, out=path, progress=False,
                 sensor_dropout=0.5)  # fmt: skip
    assert reproduce.main([str(a), "--against", str(b)]) == 0
    assert "1/1 rows bit-identical" in capsys.readouterr().out
    # the rerun path repeats the file's sensor settings
    seen = []

    def spy(*args, **kwargs):
        seen.append((kwargs["sensor_dropout"], kwargs["sensor_noise"]))
        return evaluate(*args, **kwargs)

    monkeypatch.setattr(reproduce, "evaluate", spy)
    assert reproduce.main([str(a), "--episodes", "1", "--workers", "1"]) == 0
    assert seen == [(0.5, "off")]
    capsys.readouterr()
    clean = tmp_path / "clean.json"
    evaluate("random", "UnscrewCap-v0", episodes=1, workers=1, out=clean, progress=False)
    assert reproduce.main([str(a), "--against", str(clean)]) == 2
    assert "another sensor_dropout" in capsys.readouterr().err
