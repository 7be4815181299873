"""Train HACo or a baseline on a HACo-Bench dataset (``haco-bench train --policy NAME``).

``NAME`` is one of ``registry.POLICY_TYPES`` (haco, groot, groot-tactile, vitacformer,
trex): every type trains through the same loop, windows and normalisation; the type picks
the config class and the model (``forward(batch, generator) -> (loss, logs)``).

`TrainArgs` holds every setting (the CLI's flags are generated from it). `run_training`
reads top to bottom: `prepare` (resume or init, checks, the config resolved against the
dataset, the episodes decoded into memory by ``TrainingWindows``, the model, AdamW with
linear warmup and cosine decay, optional EMA of the weights), then the loop (gradient
clipping, EMA updates); every ``checkpoint_every`` steps and at the end it writes,
atomically,

* ``out/train_state.pt``: step, model, EMA, optimizer, RNG states (what ``resume`` needs);
* ``out/config.json`` + ``out/model.safetensors``: the inference checkpoint (EMA weights
  when EMA is on), loadable with ``haco_bench.policies.load_policy(out)``.

``resume=True`` continues from ``train_state.pt`` to ``steps`` total steps with the saved
config, optimizer, EMA, RNG states and smoothed loss, so a resumed run computes what an
uninterrupted one does. It refuses settings (``SEGMENT_SETTINGS``: lr, batch size, seed,
EMA, weight decay, warmup, grad clip, the schedule's total steps, …) other than the saved
run's unless ``override=True``. Another total ``steps`` moves the cosine decay, so it changes
the learning rate the steps already trained should have had: refused, unless the first
steps' learning rates (and a model's progress schedule) agree under both totals, where the
resume is exactly the longer uninterrupted run. With ``override`` the run goes on from the
saved step under the new settings (the learning rate follows the new total's schedule from
that step on; a new seed restarts the generators from it) and opens a new segment: the
checkpoint records every segment's settings and step range (``train_state.pt`` and
``config.json`` ``extra.train.segments``). EMA weights are never dropped: turned off, the
last EMA weights stay in ``train_state.pt`` (and an EMA turned on again continues from
them); turned on for a run without one, the EMA starts from the resumed weights.
``init=DIR`` starts a new run from a checkpoint's weights and config (fine-tuning: fresh
optimizer, warmup and schedule); ``decision_weight`` oversamples the windows where the
operator changes its hand targets (``TrainingWindows``).
All randomness comes from ``seed``: a numpy generator picks the windows, a torch generator
draws flow times, noise and RTC prefixes.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import math
import os
import pickle
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tqdm import tqdm

from haco_bench import spaces
from haco_bench.data import Dataset, DatasetUnion, feature_key, load_dataset
from haco_bench.data.layout import atomic_write_bytes
from haco_bench.errors import HacoError, one_line
from haco_bench.policies import PolicyLoadError, load_policy
from haco_policy.haco import checkpoint
from haco_policy.haco.config import HacoConfig
from haco_policy.haco.windows import TrainingWindows
from haco_policy.registry import POLICY_NAMES, POLICY_TYPES

PolicyName = Literal["haco", "groot", "groot-tactile", "vitacformer", "trex"]

# config fields a fine-tune (init=) may add to its checkpoint's: new inputs, zero-initialised
INIT_EXTENSIONS = ("memory_steps", "memory_stride", "contact_memory")

STATE_FILE = "train_state.pt"

# the settings a resume checks against the saved run's (override=True lets them change)
SEGMENT_SETTINGS = (
    "steps", "batch_size", "lr", "weight_decay", "warmup", "grad_clip", "seed", "ema",
    "decision_weight", "new_lr_scale",
)  # fmt: skip


class TrainError(HacoError, ValueError):
    """Bad training arguments, or an output directory that does not fit them."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainArgs:
    """Train HACo or a baseline on one or more datasets (haco-bench collect) into a run
    directory: the inference checkpoint (config.json + model.safetensors) and train_state.pt."""

    dataset: str | Path | Dataset | DatasetUnion | Sequence[str | Path] = dataclasses.field(
        metadata={"nargs": "+", "type": str, "metavar": "DIR"}
    )
    """dataset directory (haco-bench collect); several are read as one"""
    out: str | Path = dataclasses.field(metadata={"type": str})
    """run directory: checkpoint + train_state.pt"""
    policy: PolicyName = "haco"
    """policy type: haco, or a baseline (groot, groot-tactile, vitacformer, trex)"""
    config: str | Any | Mapping[str, Any] | None = dataclasses.field(
        default=None, metadata={"type": str, "metavar": "JSON|FILE"}
    )
    """config overrides of the policy type (HacoConfig for haco): a JSON object or a file
    holding one (or, from Python, a dict or a full config)"""
    steps: int = 30_000
    """optimizer steps (the paper: 30k)"""
    batch_size: int = 32
    """windows per optimizer step"""
    lr: float = 3e-4
    """peak learning rate (AdamW, betas 0.9/0.95)"""
    weight_decay: float = 1e-4
    """AdamW weight decay on weight matrices (not on norms, biases and gates)"""
    warmup: float = 0.05
    """fraction of the steps with a linear learning-rate ramp, before the cosine decay"""
    grad_clip: float = 1.0
    """gradient norm clip"""
    seed: int = 0
    """seed of the window sampler, the flow noise and the initial weights"""
    device: str = "cpu"
    """cpu, cuda or cuda:N"""
    resume: bool = False
    """continue the run in --out"""
    override: bool = False
    """with --resume: continue although settings differ from the saved run's (lr, batch size,
    seed, EMA, weight decay, warmup, grad clip, total steps, which moves the cosine
    decay); each segment's settings are recorded in the checkpoint"""
    ema: float | None = None
    """EMA decay of the weights, e.g. 0.999 (the checkpoint then holds the EMA weights)"""
    checkpoint_every: int = 1000
    """steps between checkpoints (and at the end)"""
    keep_steps: tuple[int, ...] = dataclasses.field(default=(), metadata={"metavar": "STEP"})
    """also keep the inference checkpoint of each of these steps, in out/steps/STEP (to
    select a checkpoint over training); each a multiple of --checkpoint-every or --steps"""
    progress: bool = True
    """show a progress bar"""
    init: str | Path | None = dataclasses.field(
        default=None, metadata={"type": str, "metavar": "CHECKPOINT"}
    )
    """start from this checkpoint's weights and config (fine-tuning); --config may then only
    add a memory: memory_steps, memory_stride, contact_memory"""
    decision_weight: float = dataclasses.field(default=1.0, metadata={"metavar": "K"})
    """draw windows where the operator changes its hand targets K times as often"""
    new_lr_scale: float = dataclasses.field(default=1.0, metadata={"metavar": "K"})
    """with --init and --config: K times the learning rate for the weights --config adds"""

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "checkpoint_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise TrainError(f"{name} must be a positive integer, got {value!r}")
        for name in ("lr", "weight_decay", "grad_clip"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise TrainError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(self.warmup, int | float) and 0.0 <= self.warmup <= 1.0):
            raise TrainError(
                f"warmup must be a fraction of the steps in [0, 1], got {self.warmup!r}"
            )
        if self.ema is not None and not 0.0 < self.ema < 1.0:
            raise TrainError(f"ema must be a decay in (0, 1) or None, got {self.ema!r}")
        if not (isinstance(self.decision_weight, int | float) and self.decision_weight >= 1.0):
            raise TrainError(f"decision_weight must be a number >= 1, got {self.decision_weight!r}")
        if not (isinstance(self.new_lr_scale, int | float) and 0.0 < self.new_lr_scale <= 1000.0):
            raise TrainError(
                f"new_lr_scale must be a number in (0, 1000], got {self.new_lr_scale!r}"
            )
        for k in self.keep_steps:
            if (
                not isinstance(k, int) or isinstance(k, bool) or not 0 < k <= self.steps
                or (k % self.checkpoint_every and k != self.steps)
            ):  # fmt: skip
                raise TrainError(
                    f"keep_steps: {k!r} is not a checkpoint step (a multiple of "
                    f"checkpoint_every={self.checkpoint_every} up to steps={self.steps})"
                )
        if self.policy not in POLICY_NAMES:
            raise TrainError(f"policy must be one of {list(POLICY_NAMES)}, got {self.policy!r}")
        if self.override and not self.resume:
            raise TrainError("override applies to a resume: pass it with --resume")


@dataclasses.dataclass
class Run:
    """Everything the training loop needs, made by `prepare`."""

    args: TrainArgs
    device: torch.device
    out: Path
    state_path: Path
    cfg: Any  # the policy type's config (HacoConfig, GrootConfig, ...)
    windows: TrainingWindows
    model: torch.nn.Module
    opt: torch.optim.Optimizer
    ema_model: torch.nn.Module | None
    rng: np.random.Generator
    gen: torch.Generator
    start: int
    added: set[str]
    record: dict[str, Any]  # the run's settings and segments, saved with every checkpoint
    ema_start: int = 0  # the step the EMA began at (its decay ramps up from there)
    kept_ema: dict[str, torch.Tensor] | None = None  # EMA weights of a run resumed without EMA
    smooth: float | None = None  # the smoothed loss at ``start``
    wall_s: float = 0.0  # training time before ``start``


def train(
    dataset: str | Path | Dataset | DatasetUnion | Sequence[str | Path],
    out: str | Path,
    **settings: Any,
) -> Path:
    """Train on ``dataset`` into ``out``; returns ``out`` (a loadable checkpoint directory).
    ``settings`` are the other fields of `TrainArgs` (``config=``, ``steps=``, …).

    ``config``: a full ``HacoConfig``, or a dict of overrides on the default config whose
    cameras, history, deformation size and instructions come from the dataset. ``init``: a
    checkpoint directory whose weights and config the run starts from; ``config`` may then
    only add inputs the checkpoint lacks (``INIT_EXTENSIONS``: a memory), whose
    zero-initialised weights leave the start equal to the checkpoint; ``new_lr_scale``
    multiplies the learning rate of those added weights (from zero, Adam moves a weight by
    about the learning rate per step).
    """
    try:
        args = TrainArgs(dataset=dataset, out=out, **settings)
    except TypeError as err:
        raise TrainError(one_line(err)) from None
    return run_training(args)


def run_training(args: TrainArgs) -> Path:
    """`prepare` the run, then the loop: one optimizer step per iteration, a checkpoint every
    ``checkpoint_every`` steps and at the end."""
    run = prepare(args)
    a, model, opt, ema_model = run.args, run.model, run.opt, run.ema_model
    warmup_steps = warmup_count(a.warmup, a.steps)
    model.train()
    bar = tqdm(total=a.steps, initial=run.start, desc="train", disable=not a.progress, dynamic_ncols=True)  # fmt: skip
    smooth, t0 = run.smooth, time.perf_counter()
    segment = run.record["segments"][-1]
    logs: dict[str, float] = {}
    for step in range(run.start, a.steps):
        for group in opt.param_groups:
            group["lr"] = a.lr * group["lr_scale"] * lr_factor(step, a.steps, warmup_steps)
        if hasattr(model, "set_progress"):  # schedules inside a model (ViTacFormer's forcing)
            model.set_progress(step / a.steps)
        batch = run.windows.sample(a.batch_size, run.rng, run.device)
        loss, logs = model(batch, generator=run.gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), a.grad_clip)
        opt.step()
        if ema_model is not None:
            k = step - run.ema_start
            update_ema(ema_model, model, min(a.ema, (1 + k) / (10 + k)))
        smooth = logs["loss"] if smooth is None else 0.98 * smooth + 0.02 * logs["loss"]
        bar.update(1)
        bar.set_postfix(loss=f"{smooth:.4f}", gnorm=f"{float(grad_norm):.2f}", refresh=False)
        done = step + 1
        if done % a.checkpoint_every == 0 or done == a.steps:
            segment["end"] = done
            wall_s = run.wall_s + time.perf_counter() - t0
            state = {
                "step": done, "config": run.cfg.to_dict(), "frames": len(run.windows),
                "model": model.state_dict(), "optimizer": opt.state_dict(),
                "ema": ema_model.state_dict() if ema_model is not None else run.kept_ema,
                "ema_start": run.ema_start,
                "numpy_rng": json.dumps(run.rng.bit_generator.state),
                "torch_rng": run.gen.get_state(), "decision_weight": a.decision_weight,
                "init": run.record["init"], "new_lr_scale": a.new_lr_scale,
                "added": sorted(run.added), "policy": a.policy,
                "segments": run.record["segments"], "smooth": smooth, "wall_s": wall_s,
                "last_logs": logs,
            }  # fmt: skip
            final = ema_model if ema_model is not None else model
            if done in a.keep_steps:  # before train_state.pt: a kill between redoes the step
                write_checkpoint(run, state, final, state_written=True, out=kept_dir(run.out, done))
            write_checkpoint(run, state, final)
    bar.close()
    if run.start >= a.steps and checkpoint_step(run.out) != run.start:
        # killed after the last step's train_state.pt and before its checkpoint: write
        # that checkpoint now, from the state (the weights prepare loaded from it)
        final = ema_model if ema_model is not None else model
        write_checkpoint(run, load_state(run.state_path), final, state_written=True)
    return run.out


def checkpoint_step(out: Path) -> int | None:
    """The step of the inference checkpoint in ``out`` (None if it has none)."""
    try:
        return int(json.loads((out / checkpoint.CONFIG_FILE).read_text())["extra"]["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def kept_dir(out: str | Path, step: int) -> Path:
    """Where a run in ``out`` keeps the inference checkpoint of ``step`` (``keep_steps``)."""
    return Path(out) / "steps" / str(step)


def write_checkpoint(
    run: Run,
    state: dict[str, Any],
    model: torch.nn.Module,
    state_written: bool = False,
    out: Path | None = None,
) -> None:
    """``train_state.pt`` (unless ``state_written``), then the inference checkpoint
    (``model``'s weights; its ``extra`` from the state) into ``out`` (default the run's
    directory), each written atomically; TrainError in one line if the run directory
    cannot be written."""
    extra = {"step": state["step"], "loss": state.get("smooth"),
             "last_logs": state.get("last_logs", {}), "train": run.record,
             "wall_s": state.get("wall_s", 0.0)}  # fmt: skip
    out = run.out if out is None else out
    try:
        if not state_written:
            save_state(run.state_path, state)
        checkpoint.save(out, model, run.cfg, run.windows.stats, extra)
    except OSError as err:
        raise TrainError(f"cannot write the run directory {out}: {one_line(err)}") from None


def prepare(args: TrainArgs) -> Run:
    """Resolve the run: resume from ``train_state.pt`` (refusing other settings), or a new
    run (refusing an occupied ``out``), from ``init`` weights or fresh ones; check the
    dataset against the config, decode it, build the model, the optimizer and the RNGs."""
    dev = resolve_device(args.device)
    out = Path(args.out)
    check_out_dir(out)
    config = parse_config(args.config) if isinstance(args.config, str) else args.config
    ds = open_datasets(args.dataset)
    if ds.num_episodes == 0:
        raise TrainError(f"dataset {ds.root} has no episodes to train on")
    ptype = POLICY_TYPES[args.policy]
    state_path = out / STATE_FILE
    saved = None
    if args.resume and state_path.is_file():
        saved = load_state(state_path)
        if saved.get("policy", "haco") != args.policy:
            raise TrainError(
                f"resume: {state_path} trains policy {saved.get('policy', 'haco')!r}, not {args.policy!r}"
            )
        cfg = ptype.config_cls().from_dict(saved["config"])
        if config and resolve_config(config, ds, args.policy) != cfg:
            raise TrainError(
                f"resume: the config differs from the one {state_path} was trained with; drop config="
            )
        progress = hasattr(ptype.model_cls(), "set_progress")
        segments, changed = resume_segments(
            saved, state_path, segment_settings(args), args.override, progress
        )
    else:
        if args.resume and (out / checkpoint.CONFIG_FILE).exists():
            raise TrainError(
                f"resume: {out} holds a checkpoint but no {STATE_FILE} to resume from; choose another out"
            )
        if (out / checkpoint.CONFIG_FILE).exists() or state_path.exists():
            raise TrainError(
                f"{out} already holds a training run: pass resume=True or choose another out"
            )
        cfg = resolve_config(config, ds, args.policy)
        segments, changed = [{"start": 0, "end": 0, **segment_settings(args)}], set()
    start_weights = None
    if args.init is not None and saved is None:
        start_weights, cfg = init_weights(args.init, args.policy)
        if config:  # only inputs the checkpoint lacks, added zero-initialised
            cfg = _extend_init_config(cfg, config)
    if saved is None and args.new_lr_scale != 1.0 and not (args.init is not None and config):
        raise TrainError("new_lr_scale applies to the inputs an init= run adds with config=")
    check_dataset(cfg, ds, decisions=args.decision_weight > 1.0)

    # data: every episode decoded once; the stats go into the checkpoint (out is made by the
    # first checkpoint, so a run that fails before one leaves nothing behind)
    try:
        windows = TrainingWindows(ds, cfg, progress=args.progress, decision_weight=args.decision_weight)  # fmt: skip
    except HacoError:
        raise
    except ValueError as err:
        raise TrainError(one_line(err)) from None
    if saved is not None and saved["frames"] != len(windows):
        raise TrainError(
            f"resume: {state_path} was trained on {saved['frames']} frames, the dataset has {len(windows)}"
        )

    # model, optimizer, EMA; weight decay on matrices only (not norms, biases, gates)
    torch.manual_seed(args.seed)
    model = ptype.model_cls()(cfg).to(dev)
    # parameters the init= checkpoint lacks (added by config=): their own param groups
    added: set[str] = set(saved.get("added", [])) if saved is not None else set()
    if start_weights is not None:
        missing, unexpected = model.load_state_dict(start_weights, strict=False)
        new = [k for k in missing if not k.startswith("memory.")]
        if new or unexpected:
            raise TrainError(
                f"init: the checkpoint's weights do not fit: missing {new}, unexpected {unexpected}"
            )
        added = set(missing)
    named = list(model.named_parameters())
    wd, scale = args.weight_decay, args.new_lr_scale
    groups = [
        {"params": [p for n, p in named if n not in added and p.dim() >= 2], "weight_decay": wd, "lr_scale": 1.0},
        {"params": [p for n, p in named if n not in added and p.dim() < 2], "weight_decay": 0.0, "lr_scale": 1.0},
        {"params": [p for n, p in named if n in added and p.dim() >= 2], "weight_decay": wd, "lr_scale": scale},
        {"params": [p for n, p in named if n in added and p.dim() < 2], "weight_decay": 0.0, "lr_scale": scale},
    ]  # fmt: skip
    opt = torch.optim.AdamW([g for g in groups if g["params"]], lr=args.lr, betas=(0.9, 0.95))
    ema_model = copy.deepcopy(model).requires_grad_(False) if args.ema is not None else None
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator(dev).manual_seed(args.seed)
    start, ema_start, kept_ema, smooth, wall_s = 0, 0, None, None, 0.0
    if saved is not None:
        start = int(saved["step"])
        model.load_state_dict(saved["model"])
        # the saved param groups carry their weight decay and lr scale: keep this run's
        wanted = [(g["weight_decay"], g["lr_scale"]) for g in opt.param_groups]
        opt.load_state_dict(saved["optimizer"])
        for g, (decay, lr_scale) in zip(opt.param_groups, wanted, strict=True):
            g["weight_decay"], g["lr_scale"] = decay, lr_scale
        saved_ema = saved.get("ema")
        ema_start = int(saved.get("ema_start", 0))
        if ema_model is not None and saved_ema:
            ema_model.load_state_dict(saved_ema)
        elif ema_model is not None:  # EMA turned on (override): it starts from these weights
            ema_model.load_state_dict(saved["model"])
            ema_start = start
        else:  # EMA off: its weights stay in train_state.pt
            kept_ema = saved_ema or None
        if "seed" not in changed:  # a new seed (override) restarts the generators from it
            rng.bit_generator.state = json.loads(saved["numpy_rng"])
            gen.set_state(saved["torch_rng"])
        smooth = saved.get("smooth")
        wall_s = float(saved.get("wall_s", 0.0))

    record = {
        "steps": args.steps, "batch_size": args.batch_size, "lr": args.lr,
        "weight_decay": args.weight_decay, "warmup": args.warmup, "grad_clip": args.grad_clip,
        "seed": args.seed, "ema": args.ema, "dataset": dataset_roots(ds), "frames": len(windows),
        "decision_weight": args.decision_weight,
        "decision_share": round(windows.decision_share, 4), "new_lr_scale": args.new_lr_scale,
        "init": str(args.init) if args.init is not None else None, "segments": segments,
    }  # fmt: skip
    if saved is not None and saved.get("init") is not None:
        record["init"] = saved["init"]
    return Run(
        args=args, device=dev, out=out, state_path=state_path, cfg=cfg, windows=windows,
        model=model, opt=opt, ema_model=ema_model, rng=rng, gen=gen, start=start, added=added,
        record=record, ema_start=ema_start, kept_ema=kept_ema, smooth=smooth, wall_s=wall_s,
    )  # fmt: skip


def segment_settings(args: TrainArgs) -> dict[str, Any]:
    """The settings of ``args`` that a segment of the run records (``SEGMENT_SETTINGS``)."""
    return {name: getattr(args, name) for name in SEGMENT_SETTINGS}


def resume_segments(
    saved: Mapping[str, Any],
    state_path: Path,
    new: dict[str, Any],
    override: bool,
    progress: bool,
) -> tuple[list[dict[str, Any]], set[str]]:
    """The segments of a run resumed with settings ``new`` and the settings it changes: the
    saved segments with the last one continued (the same settings, or another total
    ``steps`` whose schedule agrees on the steps done), or, with ``override``, a new one
    from the saved step. ``progress``: the model follows ``step / steps`` too."""
    done = int(saved["step"])
    if new["steps"] < done:
        raise TrainError(
            f"resume: {state_path} is at step {done} already, past steps {new['steps']}"
        )
    segments = [dict(s) for s in saved.get("segments") or legacy_segments(state_path, done)]
    if not segments:
        if not override:
            raise TrainError(
                f"resume: {state_path} records no settings to check these against (an older trainer); pass --override to continue with them"
            )
        # the earlier settings are unknown: the saved generators go on
        return [{"start": 0, "end": done}, {"start": done, "end": done, **new}], set()
    last = segments[-1]
    changed = [n for n in SEGMENT_SETTINGS if not _same_setting(last.get(n), new[n])]
    if changed[:1] == ["steps"] and schedule_agrees(
        done, int(last["steps"]), int(new["steps"]), float(last["warmup"]), progress
    ):
        changed = changed[1:]  # the steps done are those of a run of the new total
    if not changed:
        segments[-1] = {**last, **new}
        return segments, set()
    if not override:
        cosine = (
            f" (its cosine decay ends at step {last['steps']}: another total changes the "
            "learning rate of the steps already trained)"
        )
        listed = "; ".join(
            f"{n} {last.get(n)}, not {new[n]}{cosine if n == 'steps' else ''}" for n in changed
        )
        raise TrainError(
            f"resume: {state_path} was trained with {listed}; pass --override to continue with the new settings as a new segment"
        )
    return [*segments, {"start": done, "end": done, **new}], set(changed)


def legacy_segments(state_path: Path, done: int) -> list[dict[str, Any]]:
    """The one segment of a state written before segments were recorded, from the settings
    its ``config.json`` records (none if it records none)."""
    try:
        meta = json.loads((state_path.parent / checkpoint.CONFIG_FILE).read_text())
        record = meta["extra"]["train"]
        settings = {name: record[name] for name in SEGMENT_SETTINGS}
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return [{"start": 0, "end": done, **settings}]


def _same_setting(saved: Any, new: Any) -> bool:
    if saved is None or new is None:
        return saved is None and new is None
    return float(saved) == float(new)


def schedule_agrees(done: int, old: int, new: int, warmup: float, progress: bool) -> bool:
    """Whether steps ``0 .. done - 1`` get the same learning rate (and, with ``progress``, the
    same ``step / steps``) under a total of ``old`` and of ``new`` steps."""
    w_old, w_new = warmup_count(warmup, old), warmup_count(warmup, new)
    return all(
        lr_factor(s, old, w_old) == lr_factor(s, new, w_new)
        and (not progress or s / old == s / new)
        for s in range(done)
    )


def warmup_count(warmup: float, steps: int) -> int:
    """The warmup steps of a ``steps``-step run whose first ``warmup`` fraction ramps."""
    return max(1, round(warmup * steps))


def _extend_init_config(cfg: Any, config: Any) -> HacoConfig:
    """An init= checkpoint's config with the inputs ``config`` adds (``INIT_EXTENSIONS``)."""
    if not isinstance(cfg, HacoConfig):
        raise TrainError(
            f"init: config= may add a memory to a HACo checkpoint only, not a {cfg.policy}"
        )
    if not isinstance(config, Mapping):
        raise TrainError(
            "init: the run takes the checkpoint's config; pass overrides, not a HacoConfig"
        )
    extra = dict(config)
    bad = sorted(set(extra) - set(INIT_EXTENSIONS))
    if bad:
        raise TrainError(
            f"init: the run takes the checkpoint's config; config= may only add {list(INIT_EXTENSIONS)}, got {bad}"
        )
    if cfg.memory_steps or cfg.contact_memory:
        raise TrainError("init: the checkpoint has a memory already; drop config=")
    try:
        return HacoConfig.from_dict(extra, base=cfg)
    except (TypeError, ValueError) as err:
        raise TrainError(f"init: bad config {extra}: {one_line(err)}") from None


def lr_factor(step: int, steps: int, warmup_steps: int) -> float:
    """Linear warmup to 1 over ``warmup_steps``, then cosine decay to 0 at ``steps``."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress = (step - warmup_steps) / max(1, steps - warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


@torch.no_grad()
def update_ema(ema_model: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    for e, p in zip(ema_model.parameters(), model.parameters(), strict=True):
        e.lerp_(p, 1.0 - decay)


def init_weights(
    directory: str | Path, policy: str = "haco"
) -> tuple[dict[str, torch.Tensor], Any]:
    """(state dict, config) of the ``policy``-type checkpoint in ``directory``; TrainError if
    it does not load or is of another type."""
    if not Path(directory).is_dir():
        raise TrainError(f"init: checkpoint {directory} is not a directory")
    try:
        loaded = load_policy(str(directory))
    except PolicyLoadError as err:
        raise TrainError(f"init: {err}") from None
    if loaded.config.policy != policy:
        raise TrainError(
            f"init: {directory} is a {loaded.config.policy!r} checkpoint, not {policy!r}"
        )
    return loaded.model.state_dict(), loaded.config


def load_state(path: Path) -> dict[str, Any]:
    """The training state in ``path``; TrainError in one line if it does not read as one."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, ValueError, pickle.UnpicklingError) as err:
        raise TrainError(
            f"resume: {path} is not a readable training state: {one_line(err)}"
        ) from None
    need = ("step", "config", "frames", "model", "optimizer", "numpy_rng", "torch_rng")
    if not isinstance(state, dict) or any(k not in state for k in need):
        raise TrainError(f"resume: {path} is not a training state (it lacks {list(need)})")
    return state


def check_out_dir(out: Path) -> None:
    """TrainError unless ``out`` is, or can be made as, a directory this process may write
    (checked before anything is made)."""
    probe = out
    while not probe.exists() and probe != probe.parent:  # the nearest existing ancestor
        if probe.is_symlink():
            raise TrainError(f"cannot write the run directory {out}: {probe} is a broken link")
        probe = probe.parent
    if not probe.is_dir():
        raise TrainError(f"cannot write the run directory {out}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise TrainError(f"cannot write the run directory {out}: {probe} is not writable")


def save_state(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` written atomically (a crash leaves the old state)."""
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def resolve_device(device: str) -> torch.device:
    """``torch.device(device)``; a clear TrainError if CUDA is asked for and missing."""
    try:
        dev = torch.device(device)
    except RuntimeError as err:
        raise TrainError(f"bad device {device!r}: {err}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise TrainError(
            f"device {device!r} requested but CUDA is not available (torch {torch.__version__}); use device='cpu'"
        )
    return dev


def open_datasets(
    dataset: str | Path | Dataset | DatasetUnion | Sequence[str | Path],
) -> Dataset | DatasetUnion:
    """A dataset to train on: one directory, or several read as one (``DatasetUnion``)."""
    if isinstance(dataset, Dataset | DatasetUnion):
        return dataset
    if isinstance(dataset, str | Path):
        return load_dataset(dataset)
    paths = list(dataset)
    if len(set(map(str, paths))) != len(paths):
        raise TrainError(f"--dataset lists a directory twice: {[str(p) for p in paths]}")
    if len(paths) == 1:
        return load_dataset(paths[0])
    try:
        return DatasetUnion([load_dataset(p) for p in paths])
    except ValueError as err:  # CorruptDataset included
        raise TrainError(str(err)) from None


def dataset_roots(ds: Dataset | DatasetUnion) -> str | list[str]:
    """What the run records as its dataset: the root, or the roots of a union."""
    if isinstance(ds, DatasetUnion):
        return [str(d.root) for d in ds.datasets]
    return str(ds.root)


def resolve_config(
    config: Any | Mapping[str, Any] | None, ds: Dataset | DatasetUnion, policy: str = "haco"
) -> Any:
    """The run's config of policy type ``policy``: a full config as given (instructions
    filled from the dataset if empty), or overrides on the type's defaults that take
    cameras, history, deformation size and instructions from the dataset."""
    ptype = POLICY_TYPES[policy]
    cls = ptype.config_cls()
    if isinstance(config, cls):
        if config.policy != policy:
            raise TrainError(f"the config makes a {config.policy!r} policy, not {policy!r}")
        if not config.instructions:
            return cls.from_dict({"instructions": list(ds.tasks)}, base=config)
        return config
    if config is not None and not isinstance(config, Mapping):
        raise TrainError(
            f"config for policy {policy!r} must be overrides or a {cls.__name__}, got {type(config).__name__}"
        )
    feats = ds.features
    base = cls(
        cameras=tuple(c for c in spaces.CAMERAS if feature_key(f"images/{c}") in feats),
        history=int(feats[feature_key("tactile/wrench")]["shape"][1]),
        deform_size=int(feats[feature_key("tactile/deform")]["shape"][-1]),
        instructions=tuple(ds.tasks),
        **dict(ptype.defaults),
    )
    overrides = dict(config or {})
    clash = sorted(k for k, v in ptype.defaults if k in overrides and overrides[k] != v)
    if clash:
        raise TrainError(f"policy {policy!r} fixes {clash}; drop them from the config")
    try:
        return cls.from_dict(overrides, base=base)
    except (TypeError, ValueError) as err:
        raise TrainError(f"bad {'HACo' if policy == 'haco' else policy} config: {err}") from None


def check_dataset(cfg: Any, ds: Dataset | DatasetUnion, decisions: bool = False) -> None:
    """The dataset has what the config reads: views, shapes, next state, target (and the
    nominal action when decision windows are oversampled)."""
    feats = ds.features
    need = [feature_key(f"images/{c}") for c in cfg.views]
    need += [feature_key(k) for k in ("state", "tactile/wrench", "tactile/deform", "torque")]
    need += [feature_key(k) for k in ("masks/tactile", "masks/torque")]
    need += ["observation.state_next", "action", cfg.target_key]
    need += ["action.nominal"] if decisions else []
    missing = [k for k in need if k not in feats]
    if missing:
        raise TrainError(
            f"dataset {ds.root} lacks {missing} that the config needs (cameras={list(cfg.views)})"
        )
    shapes = {
        feature_key("tactile/wrench"): [spaces.N_PADS, cfg.history, 6],
        feature_key("tactile/deform"): [spaces.N_PADS, cfg.deform_size, cfg.deform_size],
        feature_key("torque"): [cfg.history, len(spaces.HAND_JOINT_NAMES)],
        feature_key("state"): [spaces.STATE_DIM],
        cfg.target_key: [spaces.ACTION_DIM],
    }
    for key, shape in shapes.items():
        if list(feats[key]["shape"]) != shape:
            raise TrainError(
                f"dataset {key} has shape {feats[key]['shape']}, the config expects {shape}"
            )


def parse_config(text: str | None) -> dict[str, Any]:
    """``--config``: a JSON object, or the path of a file holding one."""
    if not text:
        return {}
    path = Path(text)
    try:
        data = json.loads(path.read_text() if path.is_file() else text)
    except (OSError, ValueError) as err:
        raise TrainError(f"--config is neither a JSON object nor a JSON file: {err}") from None
    if not isinstance(data, dict):
        raise TrainError(f"--config must be a JSON object, got {type(data).__name__}")
    return data
