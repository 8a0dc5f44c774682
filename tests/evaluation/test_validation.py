import json
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from vgmr.config import TriggerConfig, load_config
from vgmr.evaluation import validation
from vgmr.evaluation.validation import imagine_plans, psnr, trigger_metrics
from vgmr.models import Trigger
from vgmr.provenance import json_values
from vgmr.training.pipeline import Pipeline


def test_psnr_of_a_known_error():
    truth = np.zeros((2, 4, 4, 3), dtype=np.uint8)
    imagined = truth.copy()
    imagined[0] += 16  # MSE 256 -> 10 log10(255^2 / 256) = 24.05 dB
    imagined[1, 0, 0, 0] = 255  # one pixel of 48 off by 255 -> 10 log10(48) = 16.81 dB
    np.testing.assert_allclose(psnr(imagined, truth), [24.0478, 16.8124], atol=1e-3)


def test_trigger_precision_and_recall_at_the_threshold():
    trigger = Trigger(TriggerConfig(in_features=1, threshold=0.5, inputs="hidden"))
    with torch.no_grad():  # logit = relu(hidden) - 0.5: exits exactly where hidden > 0.5
        trigger.net[0].weight.zero_()
        trigger.net[0].weight[0, 0] = 1.0
        trigger.net[0].bias.zero_()
        trigger.net[2].weight.zero_()
        trigger.net[2].weight[0, 0] = 1.0
        trigger.net[2].bias.fill_(-0.5)
    hidden = torch.tensor([[1.0], [2.0], [-1.0], [3.0]])
    labels = torch.tensor([1.0, 0.0, 1.0, 1.0])
    metrics = trigger_metrics(trigger, hidden, labels)
    assert metrics["precision"] == 2 / 3 and metrics["recall"] == 2 / 3 and metrics["exit_rate"] == 0.75


class Shift:
    """A dynamics that adds 1 to every pixel per action, to check the plan bookkeeping."""

    def imagine(self, images, actions, states=None):
        return images + 1


def test_imagine_plans_follows_each_plan_to_its_end():
    frames = imagine_plans(Shift(), np.zeros((3, 2, 2, 3), dtype=np.uint8), [["a"], ["a", "b", "c"], ["a", "b"]],
                           batch_size=2)
    assert frames[:, 0, 0, 0].tolist() == [1, 3, 2]


class GoalShift:
    """A dynamics that adds each row's goal pixel per action, as a gate reads the goal images."""

    def imagine(self, images, actions, states=None, goal_images=None):
        return images + goal_images


def test_imagine_plans_hands_each_row_its_goal_image():
    goals = np.arange(3, dtype=np.uint8)[:, None, None, None] * np.ones((3, 2, 2, 3), dtype=np.uint8)
    frames = imagine_plans(GoalShift(), np.zeros((3, 2, 2, 3), dtype=np.uint8), [["a"], ["a", "b", "c"], ["a", "b"]],
                           batch_size=2, goal_images=goals)
    assert frames[:, 0, 0, 0].tolist() == [0, 3, 4]


@pytest.mark.slow
def test_validation_of_the_same_models_is_read_back_and_new_weights_or_settings_are_measured_again(
        trained, tmp_path, monkeypatch):
    for part in ("data", "checkpoints"):
        shutil.copytree(trained.root / part, tmp_path / "smoke" / part)
    pipeline = Pipeline(load_config("smoke"), results=tmp_path)
    measured, measure = [], validation.validate_pipeline

    def counting_measure(*args, **kwargs):
        measured.append(kwargs)
        return measure(*args, **kwargs)

    monkeypatch.setattr(validation, "validate_pipeline", counting_measure)

    first, out = validation.write_validation(pipeline, [1900], limit=8, per_task=2)
    again, _ = validation.write_validation(pipeline, [1900], limit=8, per_task=2)
    assert len(measured) == 1
    assert json.dumps(again, sort_keys=True) == json.dumps(json_values(first), sort_keys=True)

    weights = next((pipeline.checkpoint("critic") / "best").rglob("*.safetensors"))
    tensors = load_file(weights)
    name = next(iter(tensors))
    save_file({**tensors, name: tensors[name] * 1.01}, weights)  # as a retrained critic would change it
    validation.write_validation(pipeline, [1900], limit=8, per_task=2)
    assert len(measured) == 2
    assert json.loads(out.read_text())["inputs"]["weights"]["critic"] == pipeline.store.weights_digest("critic")

    validation.write_validation(pipeline, [1900], limit=8, per_task=1)
    assert [kwargs["per_task"] for kwargs in measured] == [2, 2, 1]
