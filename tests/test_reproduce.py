"""haco-bench reproduce on a tiny recipe: every stage, skip when unchanged, resume after a
kill, a changed cell set aside, one-line recipe errors."""

from __future__ import annotations

import json

import pytest
import torch

from haco_bench import reproduce as rp
from haco_bench.cli import main
from haco_bench.eval.schema import load_result

torch.set_num_threads(1)

RECIPE = """
name = "tiny"
[data.cap]
task = "UnscrewCap-v0"
episodes = 1
images = false
max_steps = 12
keep_failures = true

[policies.haco]
policy = "haco"
steps = 2
batch_size = 4
config = {d_model = 32, n_layers = 2, n_heads = 2, d_haptic = 16, haptic_layers = 1, horizon = 8, rtc_max_prefix = 4, rtc_prefix = 2, execute_steps = 4, flow_steps = 2, vocab_buckets = 64}

[select]
seeds = 1
max_steps = 4
inference = [{}, {noise_scale = 0.5}]

[evaluate]
episodes = 1
max_steps = 4
"""


def _recipe(tmp_path, text=RECIPE):
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def _state(wd):
    return json.loads((wd / "cells" / "haco__cap" / "cell.json").read_text())


def test_a_tiny_recipe_runs_every_stage_and_skips_when_unchanged(tmp_path, capsys):
    wd = tmp_path / "wd"
    path = _recipe(tmp_path)
    assert main(["reproduce", str(path), "--workdir", str(wd), "--no-progress"]) == 0
    st = _state(wd)
    assert st["done"] and set(st["stages"]) == set(rp.STAGES)
    assert all(st["stages"][s]["wall_s"] >= 0 for s in rp.STAGES)
    trained = st["stages"]["train"]["result"]  # read from the run's checkpoint
    assert trained["step"] == 2 and 0 < trained["steps_wall_s"] <= st["stages"]["train"]["wall_s"]
    assert len(st["stages"]["select"]["result"]["successes"]) == 2
    final = load_result(wd / "results" / "haco__cap.json")
    assert final["tasks"]["HACo/UnscrewCap-v0"]["seeds"][0] == 1_000_000  # eval seeds, once
    val = load_result(wd / "cells" / "haco__cap" / "select" / "1.json")
    assert val["tasks"]["HACo/UnscrewCap-v0"]["seeds"][0] == rp.VALIDATION_SEED_START
    assert val["settings"]["inference"] == {"noise_scale": 0.5}
    assert final["policy"]["name"] == val["policy"]["name"] == "tiny:haco"  # RECIPE:POLICY
    assert "tiny:haco" in (wd / "leaderboard.md").read_text()
    capsys.readouterr()
    before = (wd / "cells" / "haco__cap" / "cell.json").read_bytes()
    assert main(["reproduce", str(path), "--workdir", str(wd), "--no-progress"]) == 0
    assert (wd / "cells" / "haco__cap" / "cell.json").read_bytes() == before  # skipped
    assert "done" in capsys.readouterr().err
    # another evaluation setting: the old evaluation is set aside, not deleted, and redone
    _recipe(tmp_path, RECIPE.replace("[evaluate]\nepisodes = 1", "[evaluate]\nepisodes = 2"))
    assert main(["reproduce", str(path), "--workdir", str(wd), "--no-progress"]) == 0
    aside = wd / "cells" / "haco__cap.old-1"
    assert (aside / "cell.json").read_bytes() == before
    old = load_result(aside / "result.json")["tasks"]["HACo/UnscrewCap-v0"]
    assert len(old["episodes"]) == 1  # the result of the first evaluation setting
    assert (aside / "eval.json").exists() and not (aside / "select").exists()
    assert (
        len(
            load_result(wd / "results" / "haco__cap.json")["tasks"]["HACo/UnscrewCap-v0"][
                "episodes"
            ]
        )
        == 2
    )


def test_a_killed_run_resumes_where_it_stopped(tmp_path, monkeypatch):
    wd, path = tmp_path / "wd", _recipe(tmp_path)
    real = rp.Runner.run_eval
    calls = []

    def killed(self, *args, **kwargs):
        calls.append(args[3])
        if len(calls) == 2:  # the second validation candidate: killed
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(rp.Runner, "run_eval", killed)
    with pytest.raises(KeyboardInterrupt):
        rp.reproduce(path, workdir=wd, progress=False)
    st = _state(wd)
    assert not st["done"] and "train" in st["stages"] and "select" not in st["stages"]
    trained = (wd / "cells" / "haco__cap" / "train" / "model.safetensors").stat().st_mtime_ns
    monkeypatch.setattr(rp.Runner, "run_eval", real)
    train_calls = []
    monkeypatch.setattr(rp.Runner, "train", lambda *a: train_calls.append(a))
    rp.reproduce(path, workdir=wd, progress=False)
    assert train_calls == []  # the trained stage is not redone
    assert _state(wd)["done"]
    assert (
        wd / "cells" / "haco__cap" / "train" / "model.safetensors"
    ).stat().st_mtime_ns == trained


def test_selection_over_training_steps_uses_the_kept_checkpoints(tmp_path):
    text = RECIPE.replace("steps = 2\n", "steps = 4\ncheckpoint_every = 2\n").replace(
        "inference = [{}, {noise_scale = 0.5}]", "inference = [{}]\nsteps = [2, 4]"
    )
    wd = tmp_path / "wd"
    rp.reproduce(_recipe(tmp_path, text), workdir=wd, progress=False)
    cell = wd / "cells" / "haco__cap"
    kept = json.loads((cell / "train" / "steps" / "2" / "config.json").read_text())
    last = json.loads((cell / "train" / "config.json").read_text())
    assert kept["extra"]["step"] == 2 and last["extra"]["step"] == 4
    assert kept["weights_sha256"] != last["weights_sha256"]
    sel = _state(wd)["stages"]["select"]["result"]
    assert len(sel["successes"]) == 2 and sel["step"] == (2, 4)[sel["chosen"]]
    specs = [load_result(cell / "select" / f"{k}.json")["policy"]["spec"] for k in range(2)]
    assert specs == [str(cell / "train" / "steps" / "2"), str(cell / "train")]
    final = load_result(wd / "results" / "haco__cap.json")
    assert final["policy"]["spec"] == specs[sel["chosen"]]
    assert final["tasks"]["HACo/UnscrewCap-v0"]["seeds"][0] == 1_000_000


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name = 'x'\n[data.a]\ntask = 'UnscrewCap-v0'\n", "needs [data.NAME] and [policies.NAME]"),
        (RECIPE.replace('task = "UnscrewCap-v0"', 'task = "Nope-v0"'), "unknown task"),
        (RECIPE.replace("steps = 2\n", "steps = 2\nbogus = 1\n"), "[policies.haco] needs"),
        ("cells = [['haco', 'other']]\n" + RECIPE, "is not [policy, data]"),
        ("name = [", "not valid TOML"),
        (RECIPE.replace("[select]\n", "[select]\nsteps = [1]\n"), "not a checkpoint step"),
    ],
)
def test_bad_recipes_are_one_line_errors(tmp_path, capsys, text, message):
    path = _recipe(tmp_path, text)
    assert main(["reproduce", str(path), "--workdir", str(tmp_path / "wd")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "wd" / "cells").exists()


def test_only_names_cells_of_the_recipe(tmp_path, capsys):
    path = _recipe(tmp_path)
    assert main(["reproduce", str(path), "--only", "haco/book", "--workdir", str(tmp_path)]) == 2
    assert "not cells of" in capsys.readouterr().err


def test_the_committed_table1_recipe_loads():
    r = rp.load_recipe(rp.Path(__file__).resolve().parents[1] / "leaderboards/recipes/table1.toml")
    assert len(r.cells) == 25 and {c.policy for c in r.cells} == {
        "haco", "groot", "groot-tactile", "vitacformer", "trex"
    }  # fmt: skip
    schedule = ("steps", "batch_size", "lr", "ema", "decision_weight")  # one for every method
    assert len({json.dumps([q.get(k) for k in schedule]) for q in r.policies.values()}) == 1


def test_stop_after_select_spends_no_eval_seeds_and_a_rerun_finishes(tmp_path, monkeypatch):
    wd, path = tmp_path / "wd", _recipe(tmp_path)
    assert main(["reproduce", str(path), "--workdir", str(wd), "--no-progress",
                 "--stop-after", "select"]) == 0  # fmt: skip
    st = _state(wd)
    assert not st["done"] and set(st["stages"]) == {"collect", "train", "select"}
    assert not (wd / "cells" / "haco__cap" / "eval.json").exists()
    assert not (wd / "results").exists()
    seeds = []  # the finishing run: no training, no selection, only the eval seeds
    real = rp.Runner.run_eval
    monkeypatch.setattr(rp.Runner, "run_eval", lambda self, *a, **k: seeds.append(a[3]) or real(self, *a, **k))  # fmt: skip
    monkeypatch.setattr(rp.Runner, "train", lambda *a: pytest.fail("trained again"))
    rp.reproduce(path, workdir=wd, progress=False)
    assert seeds == [None] and _state(wd)["done"]  # None: the task's eval seeds
    with pytest.raises(rp.RecipeError, match="stop_after must be one of"):
        rp.reproduce(path, workdir=wd, stop_after="evaluate")


def test_a_changed_stage_redoes_that_stage_and_the_ones_after_it(tmp_path, monkeypatch):
    wd, path = tmp_path / "wd", _recipe(tmp_path)
    calls = []
    for name in ("train", "run_eval"):
        real = getattr(rp.Runner, name)
        monkeypatch.setattr(
            rp.Runner,
            name,
            lambda self, *a, _r=real, _n=name, **k: calls.append(_n) or _r(self, *a, **k),
        )
    rp.reproduce(path, workdir=wd, progress=False)
    assert calls == ["train", "run_eval", "run_eval", "run_eval"]
    trained = _state(wd)["stages"]["train"]
    calls.clear()  # one selection candidate fewer: selection and evaluation again, not training
    _recipe(tmp_path, RECIPE.replace(", {noise_scale = 0.5}]", "]"))
    rp.reproduce(path, workdir=wd, progress=False)
    assert calls == ["run_eval", "run_eval"]
    assert _state(wd)["stages"]["train"] == trained and _state(wd)["done"]
    assert len(_state(wd)["stages"]["select"]["result"]["successes"]) == 1
    assert (wd / "cells" / "haco__cap.old-1" / "select" / "1.json").exists()
    calls.clear()  # another training setting: the whole cell again
    _recipe(tmp_path, RECIPE.replace("steps = 2\n", "steps = 3\n"))
    rp.reproduce(path, workdir=wd, progress=False)
    assert calls == ["train", "run_eval", "run_eval", "run_eval"]
    assert (wd / "cells" / "haco__cap.old-2" / "train").is_dir()
    assert rp.first_changed(_state(wd)["inputs"], _state(wd)["inputs"]) is None
