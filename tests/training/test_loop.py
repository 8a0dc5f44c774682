import csv
import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from vgmr.config import TrainConfig
from vgmr.training.loop import fit, lr_schedule, split_indices


class Regressor(torch.nn.Module):
    """y = w x + b, the smallest model with the interface `fit` needs."""

    def __init__(self):
        super().__init__()
        self.linear = torch.nn.Linear(3, 1)

    def forward(self, batch):
        return torch.nn.functional.mse_loss(self.linear(batch["x"]).squeeze(-1), batch["y"])

    def save(self, path):
        Path(path).mkdir(parents=True, exist_ok=True)
        save_file(self.state_dict(), str(Path(path) / "model.safetensors"))

    def load(self, path):
        self.load_state_dict(load_file(str(Path(path) / "model.safetensors")))


def train(model, out, collate_fn=None, config=None):
    return fit(model, make_data(), config or CONFIG, out, collate_fn or collate, fingerprint="a",
               save=model.save, load=model.load)


def make_data(n=96):
    x = torch.randn(n, 3, generator=torch.Generator().manual_seed(0))
    y = x @ torch.tensor([1.0, -2.0, 0.5]) + 0.3
    return [{"x": x[i], "y": y[i]} for i in range(n)]


def collate(rows):
    return {k: torch.stack([r[k] for r in rows]) for k in rows[0]}


CONFIG = TrainConfig(batch_size=16, lr=0.2, max_epochs=6, patience=100, checkpoint_every=2)
COSINE = TrainConfig(batch_size=16, lr=0.2, max_epochs=6, patience=100, checkpoint_every=2, schedule="cosine",
                     warmup_steps=4)


def test_warm_up_then_cosine_decay_reaches_zero_at_max_epochs():
    optimizer = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    schedule = lr_schedule(optimizer, TrainConfig(lr=1.0, max_epochs=2, schedule="cosine", warmup_steps=4),
                           steps_per_epoch=10)
    rates = []
    for _ in range(20):
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        schedule.step()
    assert rates[:4] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert rates[4] == pytest.approx(1.0) and rates[12] == pytest.approx(0.5)
    assert all(a > b for a, b in zip(rates[4:], rates[5:])) and optimizer.param_groups[0]["lr"] == pytest.approx(0.0)


def test_split_is_seeded_disjoint_and_nine_to_one():
    train, val = split_indices(100, 0.1, seed=3)
    assert len(val) == 10 and not set(train) & set(val) and split_indices(100, 0.1, seed=3) == (train, val)


def test_fit_learns_writes_metrics_and_skips_when_up_to_date(tmp_path):
    torch.manual_seed(0)
    model = Regressor()
    result = train(model, tmp_path / "stage")
    rows = list(csv.DictReader((tmp_path / "stage" / "metrics.csv").open()))
    assert len(rows) == 6 and float(rows[-1]["val_loss"]) < float(rows[0]["val_loss"]) / 10
    done = json.loads((tmp_path / "stage" / "done.json").read_text())
    assert done["git_revision"] and done["result"]["epochs"] == 6
    again = train(Regressor(), tmp_path / "stage")
    assert again.stopped == "up to date" and again.best_val_loss == result.best_val_loss


def test_validation_builds_no_autograd_graph(tmp_path):
    grad_enabled = []
    model = Regressor()
    model.linear.register_forward_hook(lambda module, inputs, output: grad_enabled.append(torch.is_grad_enabled()))
    train(model, tmp_path / "stage", config=TrainConfig(batch_size=16, lr=0.2, max_epochs=1))
    steps = (len(make_data()) - 10) // 16  # the validation split holds 10 of the 96 rows: one batch
    assert grad_enabled == [True] * steps + [False]


def test_bfloat16_training_runs_the_forward_passes_in_bfloat16_and_keeps_float32_weights(tmp_path, monkeypatch):
    monkeypatch.setattr("vgmr.training.loop.bfloat16_units", lambda: True)  # emulated where the CPU has none
    seen = []
    torch.manual_seed(0)
    model = Regressor()
    model.linear.register_forward_hook(lambda module, inputs, output: seen.append(output.dtype))
    config = TrainConfig(batch_size=16, lr=0.2, max_epochs=6, patience=100, precision="bfloat16")
    result = train(model, tmp_path / "stage", config=config)
    assert set(seen) == {torch.bfloat16}  # training and validation alike
    assert model.linear.weight.dtype == torch.float32
    torch.manual_seed(0)
    in_float32 = train(Regressor(), tmp_path / "float32", config=replace(config, precision="float32"))
    assert result.best_val_loss < 0.05 and result.best_val_loss != in_float32.best_val_loss  # it learns, otherwise
    assert json.loads((tmp_path / "stage" / "done.json").read_text())["train"]["precision"] == "bfloat16"


@pytest.mark.parametrize("units", [True, False])
def test_bfloat16_on_a_cpu_without_bfloat16_units_trains_in_float32_and_says_so(tmp_path, monkeypatch, capsys, units):
    monkeypatch.setattr("vgmr.training.loop.bfloat16_units", lambda: units)
    seen = []
    model = Regressor()
    model.linear.register_forward_hook(lambda module, inputs, output: seen.append(output.dtype))
    train(model, tmp_path / "stage", config=TrainConfig(batch_size=16, lr=0.2, max_epochs=1, precision="bfloat16"))
    trained_in = torch.bfloat16 if units else torch.float32
    assert set(seen) == {trained_in}
    assert json.loads((tmp_path / "stage" / "done.json").read_text())["precision"] == str(trained_in).split(".")[1]
    notes = [line for line in capsys.readouterr().err.splitlines() if "no bfloat16 units" in line]
    assert len(notes) == (0 if units else 1) and (units or "training in float32" in notes[0])


class Interrupt(Exception):
    pass


@pytest.mark.parametrize("config", [CONFIG, COSINE], ids=["constant", "cosine"])
def test_an_interrupted_stage_resumes_to_the_same_weights(tmp_path, config):
    torch.manual_seed(0)
    reference = Regressor()
    train(reference, tmp_path / "whole", config=config)

    calls = {"n": 0}

    def flaky_collate(rows):
        calls["n"] += 1
        if calls["n"] == 13:  # mid-epoch, after a mid-epoch checkpoint
            raise Interrupt
        return collate(rows)

    torch.manual_seed(0)
    with pytest.raises(Interrupt):
        train(Regressor(), tmp_path / "cut", flaky_collate, config)
    resumed = Regressor()
    result = train(resumed, tmp_path / "cut", config=config)
    assert result.epochs == 6
    for a, b in zip(reference.state_dict().values(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b)
    with (tmp_path / "cut" / "metrics.csv").open() as handle:
        reader = csv.DictReader(handle)
        rows = list(reader)
    assert reader.fieldnames == ["epoch", "train_loss", "val_loss", "best_val_loss", "seconds"]
    assert [int(r["epoch"]) for r in rows] == list(range(1, 7))


def test_a_budget_shorter_than_an_epoch_stops_mid_epoch_and_still_validates(tmp_path):
    import time

    batches = []

    def slow_collate(rows):
        time.sleep(0.02)  # each batch outlasts the whole budget below
        batches.append(len(rows))
        return collate(rows)

    config = TrainConfig(batch_size=16, lr=0.2, max_epochs=6, patience=100, max_minutes=0.0001)
    model = Regressor()
    result = fit(model, make_data(), config, tmp_path / "stage", slow_collate, fingerprint="a",
                 save=model.save, load=model.load)
    assert result.stopped == "budget" and result.epochs == 1
    # One training batch of the epoch's five (accelerate's loader collates one ahead), then validation.
    assert batches == [16, 16, 10]
    assert (tmp_path / "stage" / "best").is_dir() and (tmp_path / "stage" / "done.json").exists()


def test_damaged_stage_files_are_errors_naming_them_and_what_to_do(tmp_path):
    corrupt_file = b"{not json"
    from vgmr.errors import InputError

    stage = tmp_path / "stage"
    train(Regressor(), stage)
    (stage / "done.json").write_bytes(corrupt_file)
    with pytest.raises(InputError, match=rf"{stage / 'done.json'} is not valid JSON .*; delete it and train"):
        train(Regressor(), stage)
    (stage / "done.json").unlink()
    (stage / "state" / "model.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(InputError, match=rf"{stage / 'state'}: the training state cannot be read .*; delete "
                                         rf"{stage / 'state'} to train the stage from its start"):
        train(Regressor(), stage)
    (stage / "state" / "progress.json").write_bytes(corrupt_file)
    with pytest.raises(InputError, match=rf"{stage / 'state' / 'progress.json'} is not valid JSON"):
        train(Regressor(), stage)


def test_damaged_best_weights_of_a_finished_stage_are_an_error_naming_them(tmp_path):
    from vgmr.errors import InputError

    stage = tmp_path / "stage"
    train(Regressor(), stage)
    (stage / "best" / "model.safetensors").write_bytes(b"not weights")
    with pytest.raises(InputError, match=rf"{stage / 'best'}: the stage's best weights cannot be loaded"):
        train(Regressor(), stage)


def test_a_full_disk_while_checkpointing_names_the_folder_and_the_rerun_resumes(tmp_path):
    import errno

    from vgmr.errors import InputError

    stage, model = tmp_path / "stage", Regressor()
    calls = {"n": 0}

    def save_until_the_disk_fills(path):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        model.save(path)

    with pytest.raises(InputError, match=rf"{stage / 'best.tmp'}: the checkpoint cannot be written .*No space left"):
        fit(model, make_data(), CONFIG, stage, collate, fingerprint="a", save=save_until_the_disk_fills,
            load=model.load)
    assert not (stage / "best.tmp").exists() and (stage / "best").is_dir()  # the partial copy is gone
    assert train(Regressor(), stage).epochs == CONFIG.max_epochs
