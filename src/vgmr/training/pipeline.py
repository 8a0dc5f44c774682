"""The training pipeline of a scale, stage by stage, under `results/<scale>/`.

    demos      expert demonstrations (+ critic and dynamics rows)      data/demos
    vision     expert episodes on more boards, and the VLM's vision    data/perception,
               tower on their per-piece labels                         checkpoints/vision
    pretrain   VLM on the demos (BC), from that tower if it ran        checkpoints/pretrain
    rollouts   Algorithm 1 with the pre-trained policy                 data/rollouts
    posttrain  ours: D ∪ D_1 with propose + reflect (Δd) examples      checkpoints/posttrain
    reflectvlm ReflectVLM: D ∪ D_1 with propose + future-image examples checkpoints/reflectvlm
    critic     Δd from (I_t, I_{t+H}, I_g), demos + rollouts           checkpoints/critic
    trigger    confidence of the post-trained policy's proposals, on   data/trigger, checkpoints/trigger
               its own closed-loop states of unseen train boards
    dynamics   diffusion next-frame model on all transitions           checkpoints/dynamics
    validity   noisy expert episodes on more boards, and which actions  data/validity,
               the env accepts at each of their states                  checkpoints/validity
    gate_perception
               one state of many more boards, and the vision stage's   data/gate_boards,
               tower and head trained further on them and its boards:  checkpoints/gate_perception
               what the refusal gate asks about the goal's order

Every stage is skipped when its output is up to date (same fingerprint: its
config sections and its inputs' fingerprints) and resumes when interrupted.
A stage whose input is missing stops before training and names the path.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import time
from collections.abc import Callable, Collection
from dataclasses import replace
from pathlib import Path
from typing import ContextManager

from torch.utils.data import ConcatDataset, Dataset

from vgmr.config import Config, train_section_fields, training_fields
from vgmr.data import DataError, check_params, collect_demos, collect_rollouts, load_manifest
from vgmr.data.gate_boards import FIRST_SEED, collect_gate_boards
from vgmr.data.rollouts import PolicyCandidates
from vgmr.data.validity import collect_boards
from vgmr.errors import read_json
from vgmr.models import Critic, RefusalGate, Trigger, ValidityModel, VLMPolicy
from vgmr.models.dynamics import DiffusionDynamics
from vgmr.models.perception import Perception
from vgmr.models.store import CheckpointStore
from vgmr.provenance import run_info, write_record_if_changed
from vgmr.seeds import load_seeds
from vgmr.training import components
from vgmr.training.loop import is_up_to_date, read_metrics
from vgmr.training.policy import SceneExamples, examples, seeded_share, train_policy
from vgmr.training.vision import train_gate_perception, train_vision

STAGES = ("demos", "vision", "pretrain", "rollouts", "posttrain", "reflectvlm", "critic", "trigger", "dynamics",
          "validity", "gate_perception")
MODEL_STAGES = ("vision", "pretrain", "posttrain", "reflectvlm", "critic", "trigger", "dynamics", "validity",
                "gate_perception")
"""the stages that train a model (the others collect data)"""


def fingerprint(*parts) -> str:
    """A short hash of JSON-able parts: what a stage's output depends on."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class Pipeline:
    """The stages of one configuration; `run(stage)` makes that stage's output up to date."""

    def __init__(self, config: Config, results: str | Path = "results"):
        self.config = config
        self.root = Path(results) / config.scale
        self.store = CheckpointStore(config, results)

    # ---------------------------------------------------------------- paths and inputs
    def data_dir(self, name: str) -> Path:
        return self.root / "data" / name

    def checkpoint(self, name: str) -> Path:
        """Where stage `name` trains (`self.store` finds the finished model, trained or shipped)."""
        return self.store.trained_dir(name)

    def _settings(self, model: str, train: str) -> tuple[dict, dict]:
        """What a stage's fingerprint hashes of the config: the `model` section's training fields
        and the `train` section's."""
        return training_fields(getattr(self.config, model)), train_section_fields(self.config, train)

    def _data_fingerprint(self, name: str) -> str:
        stage = self.data_dir(name)
        try:
            manifest = load_manifest(stage)
            check_params(stage, image_size=self.config.env.image_size, level=self.config.env.level)
        except DataError as error:
            raise DataError(f"{error}\n(run `vgmr train {name}` first)") from None
        return fingerprint(manifest["params"], manifest["rows"])

    def model_fingerprint(self, name: str) -> str:
        return self.store.fingerprint(name)

    def load_policy(self, name: str) -> VLMPolicy:
        """A finished policy: "pretrain", "posttrain" or "reflectvlm"."""
        return self.store.load_policy(name)

    def load_vision(self) -> Perception:
        """The pre-trained vision tower with its perception head (the vision stage must have finished)."""
        return self.store.load_perception("vision")

    def load_critic(self) -> Critic:
        return self.store.load_critic()

    def load_trigger(self) -> Trigger:
        return self.store.load_trigger()

    def load_dynamics(self, gate: bool | None = None) -> DiffusionDynamics | RefusalGate:
        return self.store.load_dynamics(gate)

    def run(self, stage: str) -> None:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}; allowed: {', '.join(STAGES)}")
        getattr(self, f"_{stage}")()

    def run_all(self, measure: Callable[[str], ContextManager] | None = None) -> dict[str, float]:
        """Every stage in order, each skipped when up to date; the wall seconds of each. `measure(stage)`,
        a context manager, wraps each stage as well (`vgmr reproduce` keeps its times with it)."""
        seconds = {}
        for stage in STAGES:
            start = time.perf_counter()
            with measure(stage) if measure else contextlib.nullcontext():
                self.run(stage)
            seconds[stage] = round(time.perf_counter() - start, 1)
        return seconds

    def write_record(self) -> Path:
        """`<results>/<scale>/training.json`: for every finished stage, what it made and how long
        it took (data: rows and seconds; training: result, per-epoch metrics, seconds), each with
        the git revision that made it. A small file to commit beside the results; left as it is
        when no stage changed."""
        record = {}
        for name in ("demos", "perception", "rollouts", "trigger", "validity", "gate_boards"):
            manifest = self.data_dir(name) / "manifest.json"
            if manifest.exists():
                data = read_json(manifest, f"run `vgmr train {name}` again to rewrite it")
                record[f"data/{name}"] = {k: data.get(k) for k in ("rows", "seconds_this_call", "git_revision")}
        for name in filter(self.store.has_model, MODEL_STAGES):
            folder = self.store.stage_dir(name)  # trained here, else shipped
            info = self.store.record(name)
            history = read_metrics(folder / "metrics.csv")
            record[name] = {"result": info["result"], "n_train": info["n_train"], "n_val": info["n_val"],
                            "seconds": history[-1]["seconds"] if history else 0.0, "epochs": history,
                            "git_revision": info["git_revision"], "shipped": self.store.is_shipped(name)}
        path = self.root / "training.json"
        write_record_if_changed(path, run_info(self.config, stages=record))
        return path

    # ---------------------------------------------------------------- stages
    def _demos(self) -> None:
        self.collect_demos()

    def collect_demos(self, max_shards: int | None = None) -> dict | None:
        """Expert demonstrations of the first `data.n_train_tasks` train seeds; the manifest,
        or None when `max_shards` new shards stopped it early (a rerun resumes)."""
        cfg, data, env = self.config, self.config.data, self.config.env
        seeds = load_seeds("train")
        if data.n_train_tasks > len(seeds):
            raise ValueError(f"data.n_train_tasks={data.n_train_tasks}; allowed: at most {len(seeds)}, "
                             "the seeds in seeds/train.txt")
        return collect_demos(seeds[: data.n_train_tasks], data.n_configs, self.data_dir("demos"), level=env.level,
                             image_size=env.image_size, history_len=data.history_len, horizon=data.horizon,
                             shard_size=data.shard_size, failure_rate=data.demo_failure_rate,
                             branch_rate=data.branch_rate, branch_failure_rate=data.branch_failure_rate,
                             noise_rate=data.demo_noise_rate, retry_rate=data.demo_retry_rate, max_steps=env.max_steps,
                             seed=cfg.seed, max_shards=max_shards)

    def uses_vision_stage(self) -> bool:
        """A loaded LLaVA brings its pre-trained CLIP tower; `train_vision.max_epochs=0` opts out."""
        return not self.config.vlm.pretrained_dir and self.config.train_vision.max_epochs > 0

    def _vision(self) -> None:
        cfg = self.config
        if not self.uses_vision_stage():
            return
        self.collect_perception()
        key = fingerprint("vision", *self._settings("vlm", "train_vision"), cfg.seed,
                          self._data_fingerprint("perception"))
        train_vision(VLMPolicy(cfg.vlm, seed=cfg.seed), self.data_dir("perception") / "demos", cfg.train_vision,
                     self.checkpoint("vision"), key, seed=cfg.seed, run_config=cfg)

    @staticmethod
    def board_seeds(field: str, count: int, exclude: Collection[int] = ()) -> list[int]:
        """The first `count` train seeds that are neither tuning nor held-out ones, nor in `exclude`
        (`field` names the config field that asked, for the error)."""
        reserved = set(load_seeds("tuning")) | set(load_seeds("heldout")) | set(exclude)
        seeds = [seed for seed in load_seeds("train") if seed not in reserved]
        if count > len(seeds):
            raise ValueError(f"data.{field}={count}; allowed: at most {len(seeds)}, "
                             "the train seeds that are not tuning or held-out ones"
                             + (" nor boards the policy was trained on" if exclude else ""))
        return seeds[:count]

    def collect_perception(self) -> dict:
        """Expert episodes (configuration 0) of the first `data.n_perception_tasks` train seeds
        that are neither tuning nor held-out ones: the vision tower's images and labels."""
        data, env = self.config.data, self.config.env
        seeds = self.board_seeds("n_perception_tasks", data.n_perception_tasks)
        # The demos kind alone and no retries: the vision tower needs board states, not transitions or histories.
        return collect_demos(seeds, 1, self.data_dir("perception"), level=env.level,
                             image_size=env.image_size, history_len=data.history_len, horizon=data.horizon,
                             shard_size=data.shard_size, noise_rate=data.demo_noise_rate, max_steps=env.max_steps,
                             seed=self.config.seed, kinds=("demos",))

    def _pretrain(self) -> None:
        cfg = self.config
        inputs = [self._data_fingerprint("demos"), *self._describe_inputs()]
        if self.uses_vision_stage():  # only then: checkpoints pre-trained without one stay up to date
            inputs.append(self.model_fingerprint("vision"))
        key = fingerprint("pretrain", *self._settings("vlm", "train_policy"), cfg.seed,
                          cfg.data.describe_rate, *inputs)
        policy = VLMPolicy(cfg.vlm, seed=cfg.seed)
        if self.uses_vision_stage():
            policy.load_vision_tower(self.checkpoint("vision") / "best")
        train_policy(policy, self.pretraining_examples(), cfg.train_policy, self.checkpoint("pretrain"), key,
                     seed=cfg.seed, run_config=cfg)

    def pretraining_examples(self) -> Dataset:
        """D: the demonstrations as propose examples, plus describe examples on `data.describe_source`'s rows
        when asked."""
        dataset = examples([(self.data_dir("demos") / "demos", "demos")])
        data = self.config.data
        if data.describe_rate == 0:
            return dataset
        scenes = SceneExamples(self.data_dir(data.describe_source) / "demos", data.describe_rate, seed=self.config.seed)
        return ConcatDataset([dataset, scenes])

    def _describe_inputs(self) -> list[str]:
        """What the describe examples add to a policy's fingerprint: the perception data's when
        they come from it (none for the demos, which the fingerprint has already)."""
        data = self.config.data
        if data.describe_rate and data.describe_source == "perception":
            return [self._data_fingerprint("perception")]
        return []

    def _rollouts(self) -> None:
        cfg, data, env = self.config, self.config.data, self.config.env
        policy_id = self.model_fingerprint("pretrain")
        seeds = load_seeds("train")[: data.n_rollout_tasks]
        collect_rollouts(PolicyCandidates(self.load_policy("pretrain")), seeds, data.n_rollout_configs,
                         self.data_dir("rollouts"), p_learner=data.p_learner, horizon=data.horizon, level=env.level,
                         image_size=env.image_size, history_len=data.history_len, max_steps=env.max_steps,
                         shard_size=data.shard_size, seed=cfg.seed, policy_id=policy_id,
                         num_paths=cfg.planner.num_paths, plan_noise_rate=data.plan_noise_rate)

    def _post_train(self, name: str, reflect_kind: str) -> None:
        """One round of post-training from the pre-trained weights on D ∪ D_1 (eq. 1), D subsampled
        to its share `data.replay_rate`."""
        cfg, rollouts = self.config, self.data_dir("rollouts")
        key = fingerprint(name, *self._settings("vlm", "train_posttrain"), cfg.seed,
                          cfg.data.describe_rate, cfg.data.replay_rate, self._data_fingerprint("demos"),
                          self._data_fingerprint("rollouts"), self.model_fingerprint("pretrain"),
                          *self._describe_inputs())
        replayed = seeded_share(self.pretraining_examples(), cfg.data.replay_rate, seed=cfg.seed)
        dataset = ConcatDataset([replayed, examples([(rollouts / "propose", "propose"),
                                                     (rollouts / reflect_kind, reflect_kind)])])
        train_policy(self.load_policy("pretrain"), dataset, cfg.train_posttrain, self.checkpoint(name), key,
                     seed=cfg.seed, run_config=cfg)

    def _posttrain(self) -> None:
        self._post_train("posttrain", "reflect")

    def _reflectvlm(self) -> None:
        self._post_train("reflectvlm", "reflect_image")

    def _critic(self) -> None:
        cfg = self.config
        key = fingerprint("critic", *self._settings("critic", "train_critic"), cfg.seed,
                          self._data_fingerprint("demos"), self._data_fingerprint("rollouts"))
        sources = [self.data_dir("demos") / "critic", self.data_dir("rollouts") / "critic"]
        components.train_critic(Critic(cfg.critic, seed=cfg.seed), sources, cfg.train_critic,
                                self.checkpoint("critic"), key, seed=cfg.seed, run_config=cfg)

    def _trigger(self) -> None:
        cfg = self.config
        key = fingerprint("trigger", *self._settings("trigger", "train_trigger"), cfg.seed,
                          self.trigger_data_params())
        out = self.checkpoint("trigger")
        if is_up_to_date(out, key):
            return  # skip loading the policy as well
        from vgmr.evaluation.trigger_diagnostics import read_trigger_states

        self.collect_trigger_states()
        components.train_trigger(Trigger(cfg.trigger, seed=cfg.seed), read_trigger_states(
            self.data_dir("trigger") / "trigger"), cfg.train_trigger, out, key, seed=cfg.seed, run_config=cfg)

    def trigger_seeds(self) -> list[int]:
        """The `data.n_trigger_tasks` board seeds (`board_seeds`) whose closed-loop states train the trigger,
        after the first max(n_train_tasks, n_rollout_tasks) train seeds: the boards the policy never trained on."""
        data = self.config.data
        trained = load_seeds("train")[: max(data.n_train_tasks, data.n_rollout_tasks)]
        return self.board_seeds("n_trigger_tasks", data.n_trigger_tasks, exclude=trained)

    def trigger_data_params(self) -> dict:
        """What the trigger's closed-loop states depend on: the post-trained policy, the boards, the env and
        the W candidates the planner proposes."""
        cfg = self.config
        return {"policy": self.model_fingerprint("posttrain"), "seeds": self.trigger_seeds(), "level": cfg.env.level,
                "image_size": cfg.env.image_size, "max_steps": cfg.env.max_steps,
                "width": max(cfg.planner.num_paths, cfg.planner.beam_width), "history_len": cfg.vlm.history_len}

    def collect_trigger_states(self, max_shards: int | None = None) -> dict | None:
        """The post-trained policy's closed-loop states on `trigger_seeds` (data/trigger, resumable: an
        interruption loses the shard in progress); the manifest, or None when `max_shards` new shards
        stopped it early."""
        # the closed-loop walk and its labels are the evaluation's (`policy_steps`), which sits above training
        from vgmr.evaluation.trigger_diagnostics import collect_trigger_states

        return collect_trigger_states(self.load_policy("posttrain"), self.trigger_seeds(), self.config,
                                      self.data_dir("trigger"), self.trigger_data_params(), max_shards=max_shards)

    def _dynamics(self) -> None:
        cfg = self.config
        key = fingerprint("dynamics", *self._settings("dynamics", "train_dynamics"), cfg.seed,
                          self._data_fingerprint("demos"), self._data_fingerprint("rollouts"))
        sources = [self.data_dir("demos") / "dynamics", self.data_dir("rollouts") / "dynamics"]
        # float32 weights to train; `dynamics.dtype` is the precision it samples in (load_dynamics)
        trainable = DiffusionDynamics(replace(cfg.dynamics, dtype="float32"), seed=cfg.seed)
        components.train_dynamics(trainable, sources, cfg.train_dynamics,
                                  self.checkpoint("dynamics"), key, seed=cfg.seed, run_config=cfg)

    def _validity(self) -> None:
        cfg = self.config
        self.collect_validity()
        key = fingerprint("validity", *self._settings("validity", "train_validity"), cfg.seed,
                          self._data_fingerprint("validity"))
        components.train_validity(ValidityModel(cfg.validity, seed=cfg.seed), [self.data_dir("validity") / "boards"],
                                  cfg.train_validity, self.checkpoint("validity"), key, seed=cfg.seed, run_config=cfg)

    def collect_validity(self) -> dict:
        """Noisy expert episodes (`data.n_validity_configs` configurations each) of the first
        `data.n_validity_tasks` board seeds, with a held-piece variant of each state whose hand is empty
        (`vgmr.data.validity`)."""
        data, env = self.config.data, self.config.env
        seeds = self.board_seeds("n_validity_tasks", data.n_validity_tasks)
        return collect_boards(seeds, data.n_validity_configs, self.data_dir("validity"), level=env.level,
                              image_size=env.image_size, noise_rate=data.validity_noise_rate, max_steps=env.max_steps,
                              shard_size=data.shard_size, seed=self.config.seed)

    def _gate_perception(self) -> None:
        cfg = self.config
        if not self.uses_vision_stage():
            return  # a loaded LLaVA has no perception head to train further; the gate does without one
        self.collect_perception()
        self.collect_gate_boards()
        key = fingerprint("gate_perception", *self._settings("vlm", "train_gate_perception"), cfg.seed,
                          self._data_fingerprint("perception"), self._data_fingerprint("gate_boards"),
                          self.model_fingerprint("vision"))
        sources = [(self.data_dir("perception") / "demos", "demos")]
        if cfg.data.n_gate_boards:  # an empty collection has no shard to read
            sources.append((self.data_dir("gate_boards") / "boards", "boards"))
        train_gate_perception(cfg.vlm, self.store.stage_dir("vision") / "best", sources, cfg.train_gate_perception,
                              self.checkpoint("gate_perception"), key, seed=cfg.seed, run_config=cfg)

    def gate_board_seeds(self) -> list[int]:
        """The first `data.n_gate_boards` task seeds from `FIRST_SEED` up that no file of seeds/ lists."""
        reserved = {seed for split in ("train", "tuning", "heldout", "eval") for seed in load_seeds(split)}
        free = (seed for seed in itertools.count(FIRST_SEED) if seed not in reserved)
        return list(itertools.islice(free, self.config.data.n_gate_boards))

    def collect_gate_boards(self) -> dict:
        """The initial state of configuration 0 of every `gate_board_seeds` board (`vgmr.data.gate_boards`)."""
        env = self.config.env
        return collect_gate_boards(self.gate_board_seeds(), self.data_dir("gate_boards"), level=env.level,
                                   image_size=env.image_size, shard_size=self.config.data.shard_size)
