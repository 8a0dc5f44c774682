"""`fit`: one resumable, early-stopped training stage through `accelerate`.

The same code runs on the CPU under plain `python` and on many GPUs under
`accelerate launch`. A stage directory holds:

    state/          accelerate checkpoint (model, optimiser, RNG) + progress.json
    best/           the model with the lowest validation loss (`save_pretrained`)
    metrics.csv     one row per epoch
    done.json       written last: the stage is up to date for this fingerprint

An interrupted stage resumes from `state/` (at most one epoch, or
`checkpoint_every` steps, is lost); a finished one with the same fingerprint is
skipped.
"""

from __future__ import annotations

import contextlib
import csv
import math
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from accelerate import Accelerator
from safetensors import SafetensorError
from torch.utils.data import DataLoader, Dataset, Subset

from vgmr.config import TrainConfig
from vgmr.errors import DEFAULT_ADVICE, InputError, read_json, writing
from vgmr.progress import tqdm
from vgmr.provenance import bfloat16_units, host, run_info, write_json_atomic

METRICS = ["epoch", "train_loss", "val_loss", "best_val_loss", "seconds"]
"""columns of metrics.csv, in order (the checkpointed history is JSON with sorted keys)"""


@dataclass
class FitResult:
    best_val_loss: float
    epochs: int
    stopped: str
    """why training ended: "patience", "max_epochs", "budget", or "up to date" """


def is_up_to_date(out_dir: str | Path, fingerprint: str) -> bool:
    """Whether the stage in `out_dir` finished with this fingerprint (a corrupt done.json is an
    `InputError` naming it)."""
    done = Path(out_dir) / "done.json"
    return done.exists() and _read_done(done).get("fingerprint") == fingerprint


def _read_done(done: Path) -> dict:
    return read_json(done, "delete it and train the stage again (it resumes from its state/ when that is intact)")


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """A seeded random split of range(n) into (train, validation), validation non-empty."""
    if n < 2:
        raise ValueError(f"need at least 2 examples to split into train and validation, got {n}")
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).tolist()
    n_val = min(n - 1, max(1, round(n * val_fraction)))
    return sorted(order[n_val:]), sorted(order[:n_val])


def fit(
    objective: torch.nn.Module,
    dataset: Dataset,
    config: TrainConfig,
    out_dir: str | Path,
    collate_fn: Callable[[list], Any],
    fingerprint: str,
    save: Callable[[Path], None],
    load: Callable[[Path], None],
    seed: int = 0,
    run_config: Any = None,
) -> FitResult:
    """Minimise `objective(batch)` (a module whose forward returns the scalar loss) over `dataset`.

    The objective wraps the model being trained, so that `accelerate`'s
    distributed wrapper sees every forward pass. `save(dir)` writes the model's
    checkpoint (`save_pretrained`) and `load(dir)` reads one back into it.
    `fingerprint` names the data and settings; a stage finished with the same one
    is skipped, a different one starts afresh. On return the model holds the
    best weights seen on validation.
    """
    out = Path(out_dir)
    done = out / "done.json"
    if is_up_to_date(out, fingerprint):
        _load_best(load, out)
        summary = _read_done(done)["result"]
        return FitResult(summary["best_val_loss"], summary["epochs"], "up to date")
    _recover_interrupted_swaps(out)
    progress = _read_progress(out, fingerprint)
    if progress is None:  # nothing to resume: start clean
        shutil.rmtree(out, ignore_errors=True)
        progress = {"fingerprint": fingerprint, "epoch": 0, "step": 0, "best": math.inf, "bad_epochs": 0,
                    "seconds": 0.0, "history": []}
    out.mkdir(parents=True, exist_ok=True)

    accelerator = Accelerator()
    precision = trained_precision(config, accelerator.device)
    _say_if_float32(config, precision)
    train_idx, val_idx = split_indices(len(dataset), config.val_fraction, seed)
    optimizer = torch.optim.AdamW(objective.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = lr_schedule(optimizer, config, steps_per_epoch=max(len(train_idx) // config.batch_size, 1))
    model, optimizer, scheduler = accelerator.prepare(objective, optimizer, scheduler)
    if (out / "state").exists():
        _load_state(accelerator, out / "state")
    val_loader = accelerator.prepare(DataLoader(Subset(dataset, val_idx), config.batch_size, collate_fn=collate_fn))

    stopped, start = "max_epochs", time.perf_counter() - progress["seconds"]
    while progress["epoch"] < config.max_epochs:
        epoch = progress["epoch"]
        train_loss = _train_epoch(accelerator, model, optimizer, scheduler, dataset, train_idx, config, precision,
                                  collate_fn, seed, out, progress, start)
        with in_precision(precision, accelerator.device):
            val_loss = evaluate_loss(model, val_loader)
        improved = val_loss < progress["best"]
        if improved:
            progress["best"] = val_loss
            if accelerator.is_main_process:
                _save_atomic(save, out / "best")
        progress.update(epoch=epoch + 1, step=0, bad_epochs=0 if improved else progress["bad_epochs"] + 1,
                        seconds=time.perf_counter() - start)
        progress["history"].append({"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss,
                                    "best_val_loss": progress["best"], "seconds": round(progress["seconds"], 1)})
        _save_state(accelerator, out, progress)
        _write_metrics(out / "metrics.csv", progress["history"])
        if progress["bad_epochs"] >= config.patience:
            stopped = "patience"
            break
        if _over_budget(config, progress["seconds"]):
            stopped = "budget"
            break
    accelerator.wait_for_everyone()
    _load_best(load, out)
    result = FitResult(progress["best"], progress["epoch"], stopped)
    write_json_atomic(done, run_info(run_config or {}, fingerprint=fingerprint, train=asdict(config),
                                     precision=precision,
                                     result=asdict(result), n_train=len(train_idx), n_val=len(val_idx)))
    return result


def lr_schedule(optimizer: torch.optim.Optimizer, config: TrainConfig, steps_per_epoch: int):
    """Linear warm-up over `warmup_steps`, then constant or cosine decay to 0 at `max_epochs`."""
    total = max(config.max_epochs * steps_per_epoch, config.warmup_steps + 1)

    def factor(step: int) -> float:
        if step < config.warmup_steps:
            return (step + 1) / config.warmup_steps
        if config.schedule == "constant":
            return 1.0
        done = (step - config.warmup_steps) / max(total - config.warmup_steps, 1)
        return 0.5 * (1 + math.cos(math.pi * min(done, 1.0)))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def _train_epoch(accelerator, model, optimizer, scheduler, dataset, train_idx, config, precision, collate_fn, seed, out,
                 progress, start) -> float:
    """One pass over the training split in `precision`, resuming mid-epoch at `progress["step"]`."""
    # The shuffle depends on (seed, epoch) only, so a resumed epoch replays the same order.
    order = torch.Generator().manual_seed(seed * 100_003 + progress["epoch"])
    loader = accelerator.prepare(DataLoader(Subset(dataset, train_idx), config.batch_size, shuffle=True,
                                            generator=order, collate_fn=collate_fn,
                                            drop_last=len(train_idx) > config.batch_size))
    skipped = progress["step"]
    batches = accelerator.skip_first_batches(loader, skipped) if skipped else loader
    model.train()
    total, count = 0.0, 0
    bar = tqdm(batches, desc=f"{out.name} epoch {progress['epoch'] + 1}", total=len(loader), initial=skipped,
               disable=not accelerator.is_local_main_process, leave=False)
    for batch in bar:
        with in_precision(precision, accelerator.device):
            loss = model(batch)
        accelerator.backward(loss)
        optimizer.step()
        scheduler.step()
        optimizer.zero_grad()
        total, count = total + loss.item(), count + 1
        progress["step"] += 1
        bar.set_postfix(loss=f"{total / count:.4f}")
        if config.checkpoint_every and progress["step"] % config.checkpoint_every == 0:
            progress["seconds"] = time.perf_counter() - start
            _save_state(accelerator, out, progress)
        if _over_budget(config, time.perf_counter() - start):
            break  # an epoch longer than the budget ends early: validate what was learnt
    return total / max(count, 1)


def _over_budget(config: TrainConfig, seconds: float) -> bool:
    return bool(config.max_minutes) and seconds > 60 * config.max_minutes


def in_precision(precision: str, device: torch.device) -> torch.autocast:
    """The context training's forward passes run in on `device`: autocast to bfloat16 when `precision`
    (`trained_precision`'s answer) is bfloat16 (the backward pass follows the forward's types), else a
    context that changes nothing."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bfloat16")


def trained_precision(config: TrainConfig, device: torch.device) -> str:
    """The precision a stage trains in on `device`: bfloat16 where asked and computed natively (a CUDA GPU
    that supports it, a CPU with AVX-512 BF16 or AMX), else float32. Emulated bfloat16 took 11x float32's time
    a step (AVX2 AMD EPYC), and the two reach the same validation loss, so a recipe that asks for it stays fast
    everywhere."""
    if config.precision != "bfloat16":
        return config.precision
    native = torch.cuda.is_bf16_supported() if device.type == "cuda" else device.type == "cpu" and bfloat16_units()
    return "bfloat16" if native else "float32"


def _say_if_float32(config: TrainConfig, precision: str) -> None:
    if config.precision == "bfloat16" and precision == "float32":
        print(f"note: precision bfloat16 asked, but {host()} has no bfloat16 units: training in float32 (the same "
              "validation loss in the probes; emulated bfloat16 takes several times as long a step)",
              file=sys.stderr, flush=True)


@torch.no_grad()
def evaluate_loss(model: torch.nn.Module, loader) -> float:
    """Mean per-example loss of `model` over `loader`."""
    model.eval()
    total, count = 0.0, 0
    for batch in loader:
        size = _batch_size(batch)
        total, count = total + model(batch).item() * size, count + size
    model.train()
    return total / max(count, 1)


def _batch_size(batch) -> int:
    first = next(iter(batch.values())) if isinstance(batch, dict) else batch[0]
    return len(first)


def _read_progress(out: Path, fingerprint: str) -> dict | None:
    path = out / "state" / "progress.json"
    if not path.exists():
        return None
    progress = read_json(path, f"delete {path.parent} to train the stage from its start")
    return progress if progress.get("fingerprint") == fingerprint else None


def _load_state(accelerator: Accelerator, state: Path) -> None:
    """Resume from the checkpoint in `state`; a damaged one is an `InputError` naming it."""
    try:
        accelerator.load_state(str(state))
    except Exception as error:  # safetensors, torch.load and accelerate raise many types for a damaged file
        raise InputError(f"{state}: the training state cannot be read ({type(error).__name__}: {error}); "
                         f"delete {state} to train the stage from its start") from error


def _load_best(load: Callable[[Path], None], out: Path) -> None:
    """Load the stage's best weights; damaged ones are an `InputError` naming them."""
    try:
        load(out / "best")
    except Exception as error:  # as above: each model's loader raises its own types
        raise InputError(f"{out / 'best'}: the stage's best weights cannot be loaded ({type(error).__name__}: "
                         f"{error}); delete {out} and train the stage again") from error


def _save_state(accelerator: Accelerator, out: Path, progress: dict) -> None:
    """Checkpoint to state.tmp, then swap it in, so a crash never leaves half a checkpoint."""
    if not accelerator.is_main_process:
        return
    tmp = out / "state.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    with _checkpointing(tmp):
        accelerator.save_state(str(tmp))
        write_json_atomic(tmp / "progress.json", progress)
    _swap_in(tmp, out / "state")


def _save_atomic(save: Callable[[Path], None], path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    with _checkpointing(tmp):
        save(tmp)
    _swap_in(tmp, path)


@contextlib.contextmanager
def _checkpointing(tmp: Path) -> Iterator[None]:
    """A checkpoint write into `tmp` that fails (a full disk, a read-only folder: torch raises
    RuntimeError, safetensors its own type) removes the partial copy and is an `InputError` naming it."""
    try:
        yield
    except (OSError, RuntimeError, SafetensorError) as error:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(f"{tmp}: the checkpoint cannot be written ({type(error).__name__}: {error}); "
                         f"{DEFAULT_ADVICE} (the stage resumes from its last checkpoint)") from error


def _swap_in(tmp: Path, path: Path) -> None:
    old = path.with_name(path.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if path.exists():
        path.rename(old)
    tmp.rename(path)
    shutil.rmtree(old, ignore_errors=True)


def _write_metrics(path: Path, history: list[dict]) -> None:
    """metrics.csv from the checkpointed history, so that a resumed stage never repeats a row."""
    tmp = path.with_suffix(".tmp")
    with writing(path), tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=METRICS)
        writer.writeheader()
        writer.writerows(history)
    tmp.replace(path)


def read_metrics(path: Path) -> list[dict]:
    """The per-epoch rows of a finished stage's metrics.csv (trained or shipped), numbers typed."""
    with path.open(newline="") as handle:
        return [{"epoch": int(row["epoch"]), **{name: float(row[name]) for name in METRICS[1:]}}
                for row in csv.DictReader(handle)]


def _recover_interrupted_swaps(out: Path) -> None:
    """Undo a `_swap_in` cut between its two renames."""
    for name in ("state", "best"):
        old = out / f"{name}.old"
        if old.exists() and not (out / name).exists():
            old.rename(out / name)
