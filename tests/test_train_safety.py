"""What `train` guarantees about a run directory: a resume checks the settings it resumes
(another setting only with ``override``, which records each segment), keeps the EMA
weights and the smoothed loss, and bad output paths, datasets and states fail in one line
with nothing left behind."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from safetensors.torch import load_file

import haco_policy.train as train_mod
from haco_bench.cli import main as cli_main
from haco_bench.collect import collect
from haco_policy.train import TrainError, lr_factor, train

torch.set_num_threads(1)

TINY = dict(
    d_model=32, n_layers=1, n_heads=2, d_haptic=16, haptic_layers=1, image_size=16,
    cnn_channels=[8, 16], horizon=8, rtc_max_prefix=2, rtc_prefix=1, execute_steps=4,
    flow_steps=2, vocab_buckets=16,
)  # fmt: skip
KW = dict(config=TINY, batch_size=4, lr=1e-3, seed=1, progress=False)


def state(out):
    return torch.load(out / "train_state.pt", weights_only=True)


def extra(out):
    return json.loads((out / "config.json").read_text())["extra"]


def same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_an_interrupted_run_resumes_bit_for_bit_with_its_smoothed_loss(
    tiny_dataset, tmp_path, monkeypatch
):
    """Killed right after its step-3 checkpoint and rerun: weights, EMA, optimizer, the
    smoothed loss and the recorded settings equal the uninterrupted run's."""
    kw = dict(KW, steps=6, checkpoint_every=1, ema=0.9)
    whole = train(tiny_dataset, tmp_path / "whole", **kw)
    save = train_mod.checkpoint.save

    def crash_after_step_3(out, model, cfg, stats, extra):
        save(out, model, cfg, stats, extra)
        if extra["step"] == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_mod.checkpoint, "save", crash_after_step_3)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_dataset, tmp_path / "cut", **kw)
    monkeypatch.undo()
    assert state(tmp_path / "cut")["step"] == 3
    cut = train(tiny_dataset, tmp_path / "cut", resume=True, **kw)
    a, b = state(whole), state(cut)
    assert a["step"] == b["step"] == 6
    assert same(a["model"], b["model"]) and same(a["ema"], b["ema"])
    assert a["optimizer"]["param_groups"] == b["optimizer"]["param_groups"]
    assert a["smooth"] == b["smooth"] == extra(cut)["loss"] == extra(whole)["loss"]
    assert extra(cut)["train"] == extra(whole)["train"]
    assert extra(cut)["train"]["segments"] == [
        {"start": 0, "end": 6, "steps": 6, "batch_size": 4, "lr": 1e-3, "weight_decay": 1e-4,
         "warmup": 0.05, "grad_clip": 1.0, "seed": 1, "ema": 0.9, "decision_weight": 1.0,
         "new_lr_scale": 1.0},
    ]  # fmt: skip


def test_a_kill_between_the_last_state_and_its_checkpoint_is_mended_on_resume(
    tiny_dataset, tmp_path, monkeypatch
):
    """Killed after the last step's train_state.pt and before its checkpoint: the resume,
    with no step left to train, writes that checkpoint, equal to the uninterrupted run's."""
    kw = dict(KW, steps=4, checkpoint_every=2, ema=0.9)
    whole = train(tiny_dataset, tmp_path / "whole", **kw)

    def killed_on_the_last(out, model, cfg, stats, extra):
        if extra["step"] == 4:
            raise KeyboardInterrupt
        save(out, model, cfg, stats, extra)

    save = train_mod.checkpoint.save
    monkeypatch.setattr(train_mod.checkpoint, "save", killed_on_the_last)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_dataset, tmp_path / "cut", **kw)
    monkeypatch.undo()
    cut = tmp_path / "cut"
    assert state(cut)["step"] == 4 and extra(cut)["step"] == 2  # the stale checkpoint
    train(tiny_dataset, cut, resume=True, **kw)
    a, b = extra(whole), extra(cut)
    assert b["step"] == 4 and a["loss"] == b["loss"] and a["last_logs"] == b["last_logs"]
    assert a["train"] == b["train"] and a["wall_s"] > 0 and b["wall_s"] > 0
    assert (
        load_file(whole / "model.safetensors").keys() == load_file(cut / "model.safetensors").keys()
    )
    assert same(load_file(whole / "model.safetensors"), load_file(cut / "model.safetensors"))


def test_kept_steps_hold_their_step_checkpoints_and_survive_a_kill(
    tiny_dataset, tmp_path, monkeypatch
):
    """``keep_steps``: out/steps/STEP holds the inference checkpoint the run wrote at STEP
    (a kill after it and before the step's train state redoes the step on resume, to the
    same weights); a step that is not a checkpoint step is refused in one line."""
    kw = dict(KW, steps=4, checkpoint_every=1, ema=0.9, keep_steps=(2, 4))
    whole = train(tiny_dataset, tmp_path / "whole", **kw)
    kept = whole / "steps" / "2"
    assert extra(kept)["step"] == 2 and extra(whole / "steps" / "4")["step"] == 4
    assert same(load_file(whole / "steps" / "4" / "model.safetensors"),
                load_file(whole / "model.safetensors"))  # fmt: skip
    assert not same(load_file(kept / "model.safetensors"), load_file(whole / "model.safetensors"))
    saved = train_mod.save_state

    def killed_after_the_kept_checkpoint(path, st):
        if st["step"] == 2:
            raise KeyboardInterrupt
        saved(path, st)

    monkeypatch.setattr(train_mod, "save_state", killed_after_the_kept_checkpoint)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_dataset, tmp_path / "cut", **kw)
    monkeypatch.undo()
    cut = tmp_path / "cut"
    assert state(cut)["step"] == 1 and extra(cut / "steps" / "2")["step"] == 2
    train(tiny_dataset, cut, resume=True, **kw)
    for step in ("2", "4"):
        a, b = (load_file(r / "steps" / step / "model.safetensors") for r in (whole, cut))
        assert same(a, b)
    with pytest.raises(TrainError, match="keep_steps: 3 is not a checkpoint step"):
        train(tiny_dataset, tmp_path / "bad", **dict(kw, checkpoint_every=2, keep_steps=(3,)))
    assert not (tmp_path / "bad").exists()


@pytest.fixture(scope="module")
def four_steps(tiny_dataset, tmp_path_factory):
    """A 4-step run of ``KW`` (no EMA): copy it before resuming it."""
    return train(tiny_dataset, tmp_path_factory.mktemp("four") / "run", steps=4, **KW)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"lr": 2e-3}, "lr 0.001, not 0.002"),
        ({"batch_size": 2}, "batch_size 4, not 2"),
        ({"seed": 7}, "seed 1, not 7"),
        ({"ema": 0.9}, "ema None, not 0.9"),
        ({"weight_decay": 0.0}, "weight_decay 0.0001, not 0.0"),
        ({"warmup": 0.5}, "warmup 0.05, not 0.5"),
        ({"grad_clip": 0.5}, "grad_clip 1.0, not 0.5"),
        ({"steps": 8}, r"steps 4, not 8 \(its cosine decay ends at step 4"),
        ({"lr": 2e-3, "seed": 7}, "lr 0.001, not 0.002; seed 1, not 7"),
    ],
)
def test_a_resume_refuses_other_settings_unless_overridden(
    tiny_dataset, four_steps, tmp_path, change, message
):
    out = shutil.copytree(four_steps, tmp_path / "run")
    before = (out / "train_state.pt").read_bytes(), (out / "config.json").read_bytes()
    with pytest.raises(TrainError, match=f"resume: .*train_state.pt was trained with {message}.*--override"):  # fmt: skip
        train(tiny_dataset, out, resume=True, **{**KW, "steps": 4, **change})
    assert ((out / "train_state.pt").read_bytes(), (out / "config.json").read_bytes()) == before


def test_a_resume_to_more_steps_is_refused_where_the_schedule_moves(tiny_dataset, tmp_path):
    """4 -> 8 steps changes the learning rate of step 2 (0.75 vs 0.95 of the peak): refused;
    2 -> 4 leaves steps 0 and 1 at the peak: the resume is the 4-step run (one segment).
    Fewer steps than done is refused even with override."""
    assert lr_factor(2, 4, 1) != lr_factor(2, 8, 1)
    assert [lr_factor(s, 2, 1) for s in (0, 1)] == [lr_factor(s, 4, 1) for s in (0, 1)]
    out = train(tiny_dataset, tmp_path / "two", steps=2, **KW)
    train(tiny_dataset, out, steps=4, resume=True, **KW)
    assert [(s["start"], s["end"], s["steps"]) for s in extra(out)["train"]["segments"]] == [
        (0, 4, 4)
    ]
    with pytest.raises(TrainError, match="is at step 4 already, past steps 3"):
        train(tiny_dataset, out, steps=3, resume=True, override=True, **KW)
    with pytest.raises(TrainError, match="override applies to a resume"):
        train(tiny_dataset, tmp_path / "x", steps=3, override=True, **KW)


def test_override_records_every_segment_and_trains_with_the_new_settings(tiny_dataset, tmp_path):
    out = train(tiny_dataset, tmp_path / "run", steps=4, **KW)
    new = dict(KW, lr=5e-4, batch_size=2, weight_decay=0.5, grad_clip=0.25)
    train(tiny_dataset, out, steps=6, resume=True, override=True, **new)
    segments = state(out)["segments"]
    assert segments == extra(out)["train"]["segments"]
    assert [(s["start"], s["end"]) for s in segments] == [(0, 4), (4, 6)]
    assert [(s["lr"], s["batch_size"], s["weight_decay"], s["steps"]) for s in segments] == [
        (1e-3, 4, 1e-4, 4), (5e-4, 2, 0.5, 6),
    ]  # fmt: skip
    record = extra(out)["train"]
    assert (record["lr"], record["steps"], record["weight_decay"]) == (5e-4, 6, 0.5)
    # the saved optimizer's settings are replaced by the new ones (decay on matrices only);
    # its last step (5) ran on the 6-step schedule at the new peak
    groups = state(out)["optimizer"]["param_groups"]
    assert [g["weight_decay"] for g in groups] == [0.5, 0.0]
    assert groups[0]["lr"] == pytest.approx(5e-4 * lr_factor(5, 6, 1))
    # another total is a new segment too; a rerun of a finished run changes nothing
    train(tiny_dataset, out, steps=7, resume=True, override=True, **new)
    segments = state(out)["segments"]
    assert [(s["start"], s["end"], s["steps"]) for s in segments] == [(0, 4, 4), (4, 6, 6), (6, 7, 7)]  # fmt: skip
    before = (out / "train_state.pt").read_bytes()
    train(tiny_dataset, out, steps=7, resume=True, **new)
    assert (out / "train_state.pt").read_bytes() == before


def test_the_ema_weights_are_never_dropped(tiny_dataset, tmp_path):
    """EMA off on resume (override): its weights stay in train_state.pt and the checkpoint
    holds the trained weights; on again, the EMA goes on from the kept weights."""
    out = train(tiny_dataset, tmp_path / "ema", steps=2, ema=0.9, **KW)
    ema2 = state(out)["ema"]
    with pytest.raises(TrainError, match="ema 0.9, not None"):
        train(tiny_dataset, out, steps=3, resume=True, **KW)
    train(tiny_dataset, out, steps=3, resume=True, override=True, **KW)
    off = state(out)
    assert same(off["ema"], ema2)
    weights = load_file(out / "model.safetensors")
    assert same({k: weights[f"model.{k}"] for k in off["model"]}, off["model"])
    train(tiny_dataset, out, steps=4, resume=True, override=True, ema=0.9, **KW)
    on = state(out)
    assert on["ema"].keys() == ema2.keys() and not same(on["ema"], ema2)
    assert [seg["ema"] for seg in on["segments"]] == [0.9, None, 0.9]


def test_an_ema_turned_on_starts_from_the_resumed_weights(tiny_dataset, tmp_path, monkeypatch):
    """A run without EMA resumed with ema 0.9 (override): the EMA starts at the step-2
    weights and its decay ramps from there, min(0.9, (1 + k) / (10 + k)) at step 2 + k."""
    out = train(tiny_dataset, tmp_path / "plain", steps=2, **KW)
    assert state(out)["ema"] is None
    start = state(out)["model"]
    seen = {}
    save_state = train_mod.save_state

    def record(path, st):
        seen[st["step"]] = {k: v.clone() for k, v in st["model"].items()}
        save_state(path, st)

    monkeypatch.setattr(train_mod, "save_state", record)
    train(tiny_dataset, out, steps=4, checkpoint_every=1, resume=True, override=True, ema=0.9, **KW)  # fmt: skip
    monkeypatch.undo()
    s = state(out)
    assert s["ema_start"] == 2
    cfg = train_mod.POLICY_TYPES["haco"].config_cls().from_dict(s["config"])
    params = [n for n, _ in train_mod.POLICY_TYPES["haco"].model_cls()(cfg).named_parameters()]
    ema = {n: start[n].clone() for n in params}
    for k, done in enumerate((3, 4)):
        for n in params:
            ema[n].lerp_(seen[done][n], 1.0 - min(0.9, (1 + k) / (10 + k)))
    assert all(torch.equal(s["ema"][n], ema[n]) for n in params)
    weights = load_file(out / "model.safetensors")  # the checkpoint holds the EMA weights
    assert all(torch.equal(weights[f"model.{n}"], s["ema"][n]) for n in params)


def test_an_unwritable_run_directory_fails_in_one_line_leaving_nothing(
    tiny_dataset, tmp_path, capsys
):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out in (afile / "run", afile / "a" / "b", afile):
        with pytest.raises(TrainError, match=f"cannot write the run directory {out}: {afile} is not a directory"):  # fmt: skip
            train(tiny_dataset, out, steps=1, **KW)
    argv = ["train", "--dataset", str(tiny_dataset.root), "--out", str(afile / "run"),
            "--config", json.dumps(TINY), "--steps", "1", "--no-progress"]  # fmt: skip
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"haco-bench: error: cannot write the run directory {afile / 'run'}: {afile} is not a directory"  # fmt: skip
    assert afile.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_a_failed_write_is_a_one_line_error(tiny_dataset, tmp_path, monkeypatch):
    def full(path, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(train_mod, "atomic_write_bytes", full)
    with pytest.raises(TrainError, match=r"cannot write the run directory .*run: \[Errno 28\] No space"):  # fmt: skip
        train(tiny_dataset, tmp_path / "run", steps=1, **KW)


def test_a_bad_dataset_fails_in_one_line_leaving_no_out(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "afile").write_text("x")
    collect("UnscrewCap-v0", 1, tmp_path / "none_kept", images=False, max_steps=3, progress=False)
    cases = {
        "empty": "missing meta/info.json",
        "afile": "missing meta/info.json",
        "none_kept": "has no episodes to train on",
    }
    for name, message in cases.items():
        out = tmp_path / f"out_{name}"
        argv = ["train", "--dataset", str(tmp_path / name), "--out", str(out), "--steps", "1",
                "--config", json.dumps(TINY), "--no-progress"]  # fmt: skip
        assert cli_main(argv) == 2, name
        err = capsys.readouterr().err
        assert err.startswith("haco-bench: error: ") and message in err, err
        assert err.count("\n") == 1 and not out.exists(), name


def test_a_broken_state_or_a_stateless_run_is_refused_on_resume(tiny_dataset, tmp_path):
    out = train(tiny_dataset, tmp_path / "run", steps=1, **KW)
    blob = (out / "train_state.pt").read_bytes()
    (out / "train_state.pt").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(TrainError, match="train_state.pt is not a readable training state: "):
        train(tiny_dataset, out, steps=2, resume=True, **KW)
    assert (out / "train_state.pt").read_bytes() == blob[: len(blob) // 2]
    torch.save({"step": 1}, out / "train_state.pt")
    with pytest.raises(TrainError, match="train_state.pt is not a training state"):
        train(tiny_dataset, out, steps=2, resume=True, **KW)
    (out / "train_state.pt").unlink()
    with pytest.raises(TrainError, match="holds a checkpoint but no train_state.pt"):
        train(tiny_dataset, out, steps=2, resume=True, **KW)


def test_a_new_seed_restarts_the_generators_from_it(tiny_dataset, tmp_path):
    """Resumed at step 2 with seed 7 (override), the window sampler and the noise generator
    are where a fresh seed-7 run's are after as many steps."""
    out = train(tiny_dataset, tmp_path / "run", steps=2, **KW)
    train(tiny_dataset, out, steps=4, resume=True, override=True, **{**KW, "seed": 7})
    fresh = train(tiny_dataset, tmp_path / "fresh", steps=2, **{**KW, "seed": 7})
    a, b = state(out), state(fresh)
    assert a["numpy_rng"] == b["numpy_rng"] and torch.equal(a["torch_rng"], b["torch_rng"])
    assert [(s["start"], s["seed"]) for s in a["segments"]] == [(0, 1), (2, 7)]


def test_a_state_from_before_segments_resumes_on_its_recorded_settings(tiny_dataset, tmp_path):
    """A train_state.pt without segments is checked against config.json's settings; with
    none recorded there, the resume needs override."""
    out = train(tiny_dataset, tmp_path / "run", steps=2, **KW)
    old = {k: v for k, v in state(out).items() if k not in ("segments", "smooth", "wall_s")}
    torch.save(old, out / "train_state.pt")
    with pytest.raises(TrainError, match="was trained with lr 0.001, not 0.002"):
        train(tiny_dataset, out, steps=4, resume=True, **{**KW, "lr": 2e-3})
    train(tiny_dataset, out, steps=4, resume=True, **KW)
    assert [(s["start"], s["end"]) for s in state(out)["segments"]] == [(0, 4)]
    torch.save(old, out / "train_state.pt")
    meta = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**meta, "extra": {}}))
    with pytest.raises(TrainError, match="records no settings .* pass --override"):
        train(tiny_dataset, out, steps=4, resume=True, **KW)
    train(tiny_dataset, out, steps=4, resume=True, override=True, **KW)
    assert [(s["start"], s["end"]) for s in state(out)["segments"]] == [(0, 2), (2, 4)]
