"""The paper's experiment on the simulated benchmark, one resumable stage at a time.

Every stage calls the project's (or LeRobot's) own command line, writes into ``<root>/<task>/<stage>``
and is skipped when its output is complete, so re-running the same command resumes where it stopped and
never overwrites a finished artifact. World models and verifiers trained on the demonstrations alone
(``rollout_checkpoints: 0``) go to ``world_model_demos/`` and ``verifiers_demos/``, those trained on demos
plus rollouts to ``world_model/`` and ``verifiers/``. Stages, in order:

``demos``        50 mixed-quality expert demonstrations (25 per goal)          lerobot-vital-record-sim
``base``         base diffusion policy (vision-only; ``base_vt``: visuo-tactile) lerobot-train
``rollouts``     rollouts of intermediate base checkpoints                      lerobot-vital-record-sim
``wm_data``      demonstrations + rollouts merged into one dataset              lerobot aggregate_datasets
``world_model``  joint world model (+ vision-only / tactile-only ablations)     lerobot-vital-train-world-model
``verifiers``    progress reward model + tactile alignment head                 lerobot-vital-train-verifiers
``eval_models``  world-model metrics and verifier preference accuracy           lerobot-vital-eval-*
``bundle``       base + world model + verifiers + plan in one policy directory  VitalSteeredPolicy.save_pretrained
``candidates``   each steering step's candidates executed, labelled, kept       lerobot-vital-record-candidates
``latent_verifier`` progress head on the bundle's imagined latents (rounds on  lerobot-vital-train-latent-verifier
                 ViTaL's own states: ``steered_candidate_episodes``, ``latent_rounds``)
``bundle_latent`` that head made the bundle's visual verifier                    copied into ``<bundle>/visual_verifier``
``tactile_head`` tactile alignment head on the demos + rollouts of the bundle   lerobot-vital-train-verifiers
                 (``tactile_rollouts``, ``tactile_steered_rollouts``), made its tactile verifier
``eval``         every steering method, 10 trials per goal, fixed seeds          lerobot-eval
``report``       tables, plots and JSON in ``benchmarks/results``              lerobot_vital.experiment.report
"""

from __future__ import annotations

import json
import logging
import os
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_vital.experiment.base_policy import lerobot_train_policy_args

logger = logging.getLogger(__name__)

STAGES = (
    "demos",
    "base",
    "base_vt",
    "rollouts",
    "wm_data",
    "world_model",
    "ablations",
    "verifiers",
    "eval_models",
    "bundle",
    "candidates",
    "latent_verifier",
    "bundle_latent",
    "tactile_head",
    "eval",
    "report",
)
GOALS = {"wipe": ("orange", "black"), "insertion": ("left", "right"), "pipette": ("yellow", "blue")}

#: method name -> (vital_steered mode, lookahead horizon, base policy variant)
METHODS: dict[str, tuple[str, int, str]] = {
    "base": ("base", 16, "base"),
    "visual_lookahead_8": ("visual_lookahead", 8, "base"),
    "visual_lookahead_16": ("visual_lookahead", 16, "base"),
    "tactile_sampling": ("tactile_sampling", 16, "base"),
    "tactile_guidance": ("tactile_guidance", 16, "base"),
    "naive_fusion": ("naive_fusion", 16, "base"),
    "vital": ("vital", 16, "base"),
    "base_vt": ("base", 16, "base_vt"),
    "vital_vt": ("vital", 16, "base_vt"),
}
REPO_ROOT = Path(__file__).resolve().parents[2]


def maybe_json(path: Path) -> dict | None:
    """The JSON file at ``path``, or None where there is none."""
    return json.loads(path.read_text()) if path.is_file() else None


@dataclass
class ExperimentConfig:
    """Run (or resume) the simulated experiment. Defaults reproduce the paper's protocol on 3 tasks.

    Attributes:
        root: where datasets, checkpoints and evaluation outputs go (outside git).
        tasks: tasks to run: wipe, insertion, pipette.
        stages: stages to run, in pipeline order (see the module docstring); default all.
        methods: methods evaluated in the ``eval`` stage (keys of ``METHODS``).
        image_size: side of every camera and tactile image.
        num_demos: expert demonstrations per task (half per goal).
        rollouts_per_checkpoint / rollout_checkpoints: world-model data from intermediate base checkpoints
            (the paper uses about 250 rollouts); 0 trains the world model and verifiers on the
            demonstrations alone.
        rollout_steps: explicit checkpoint steps to roll out (for example ``[250, 1500, 3000]``) instead
            of ``rollout_checkpoints`` evenly spaced ones; keeps the rollout data fixed while a longer base
            schedule adds checkpoints.
        base_steps / base_batch_size / base_save_freq: lerobot-train schedule of the base policy.
        world_model_config / world_model_ablations: world-model YAML configs (joint, then ablations).
        trials_per_goal: evaluation episodes per goal and method (paper: 10).
        eval_jobs: lerobot-eval processes run at once (one per method and goal); on a CPU machine one per
            core is faster than one process using every core.
        eval_seed: first lerobot-eval seed; the same seeds for every method.
        num_candidates: N of the steered methods.
        device: torch device for training and evaluation.
        num_threads: CPU threads per stage process (OMP_NUM_THREADS); 0 keeps the library default. On a
            shared 2-core machine 1 thread made base-policy training steps about 3x faster than 2.
        results_dir: where the report stage writes JSON, markdown and PNGs.
        base_args / world_model_args / verifier_args / eval_args: extra arguments appended to the stage's
            command line (e.g. shorter schedules for a smoke run).
        push_to_hub / hub_namespace: upload datasets and models (``<namespace>/vital-sim-<task>-<what>``).
        bundle_dir: where the ``bundle`` stage writes one steered-policy directory per task
            (``<bundle_dir>/<task>``); empty = ``<root>/<task>/bundle``.
        bundle_dtype: storage dtype of the bundle's weights (float16 halves it; loading casts back).
        eval_args / eval_name: extra ``lerobot-eval`` arguments for every evaluation, and the folder under
            ``<root>/<task>`` its results go to, so a variant (``--eval_args='[--policy.edit_steps=8]'
            --eval_name=eval_k8``) is evaluated beside the main run instead of over it.
        eval_checkpoint: the saved step of the base policies trained here that the ``eval`` stage steers
            (0: the last; 6000: ``checkpoints/006000``, so an earlier checkpoint is evaluated while the
            training goes on). Its evaluations go to ``<eval_name>_<step>`` (``eval_006000``), never taken
            for those of another checkpoint. A bundle's own base policy (``use_bundle``) is the bundle's.
        use_bundle: the ``eval`` stage evaluates the bundles instead of the trained models, so a shipped
            bundle needs no training stage; the ``*_vt`` methods steer the visuo-tactile base policy of the
            ``base_vt`` stage with the bundle's world model, verifiers, plan and steering settings (skipped
            without it).
        bundle_base: with ``use_bundle``, the vision-only methods steer the bundle's own base policy; false:
            the one the ``base`` stage trained here, with the bundle's other parts and settings as the
            ``*_vt`` methods (a new base policy, e.g. another augmentation, under the shipped steering).
        candidate_episodes / candidate_val_episodes / candidate_seed: the ``candidates`` stage records
            candidate sets with the bundle, validation episodes on seeds ``candidate_seed`` + 0.. and
            training episodes after them (apart from the evaluations' 100000+ and the benchmarks' 200000+).
        candidate_workers: episodes recorded at once.
        latent_verifier_args: extra ``lerobot-vital-train-latent-verifier`` arguments.
        steered_candidate_episodes: with more than 0, ``latent_verifier`` runs ``latent_rounds`` rounds:
            round r > 1 records that many episodes steered by ViTaL with head r - 1 (``--scorer=steered
            --edit=true``, seeds after the training seeds and the earlier rounds'), every candidate
            executed and labelled, then trains head r on the training sets and every steered set so far
            (``<task>/latent_verifier_<r>``); the last head is the one ``bundle_latent`` ships and
            ``eval_verifier=latent`` evaluates.
        latent_rounds: rounds of the latent head when ``steered_candidate_episodes`` is above 0.
        branch_world_model_steps / branch_world_model_args: with steps above 0, ``latent_verifier`` first
            trains the world model's dynamics on for that many steps on the training candidate sets' real
            branches beside its own data (``--init_from`` the ``world_model`` stage's model, or the
            bundle's: encoders and decoders kept; ``--branches``; extra ``lerobot-vital-train-world-model``
            arguments; ``<task>/world_model_branches``) and makes it the bundle's world model, which the
            latent heads are then trained on (a world model that has seen the candidates' own failures,
            such as the pipette's dropper let go, which demonstrations never show).
        eval_verifier: the visual verifier the steered methods are evaluated with: ``progress`` (the
            ``verifiers`` stage's, or the bundle's) or ``latent`` (the ``latent_verifier`` stage's).
        tactile_rollouts / tactile_steered_rollouts: with either above 0, ``tactile_head`` records that
            many episodes of the bundle's base policy (seeds from ``tactile_seed``) and of the bundle steered
            by ViTaL (from ``tactile_seed`` + 10000), trains a tactile alignment head on them and the
            demonstrations (the states the policy presses in, which scripted demonstrations rarely show),
            makes it the bundle's tactile verifier, and the steered methods are evaluated with it.
        tactile_world_model_steps / tactile_world_model_args: with steps above 0, ``tactile_head`` first
            trains the bundle's world model's dynamics on for that many steps on the same data
            (``--init_from``: encoders and decoders kept; extra ``lerobot-vital-train-world-model``
            arguments), trains the head on that model's predictions and ships both, the model as the
            bundle's ``tactile_world_model`` (``policy.tactile_world_model_path``: the tactile stage reads
            it, the visual lookahead keeps the world model its latent head was trained on).
    """

    root: str = "/work/vital_runs"
    tasks: list[str] = field(default_factory=lambda: ["wipe", "insertion", "pipette"])
    stages: list[str] = field(default_factory=lambda: list(STAGES))
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    image_size: int = 64
    num_demos: int = 50
    rollouts_per_checkpoint: int = 50
    rollout_checkpoints: int = 5
    rollout_steps: list[int] = field(default_factory=list)
    base_steps: int = 30000
    base_batch_size: int = 32
    base_save_freq: int = 250
    world_model_config: str = "configs/world_model/sim.yaml"
    world_model_ablations: list[str] = field(
        default_factory=lambda: [
            "configs/world_model/sim_vision_only.yaml",
            "configs/world_model/sim_tactile_only.yaml",
        ]
    )
    trials_per_goal: int = 10
    eval_jobs: int = 1
    eval_seed: int = 100000
    num_candidates: int = 10
    device: str = "cpu"
    num_threads: int = 0
    results_dir: str = "benchmarks/results"
    base_args: list[str] = field(default_factory=list)
    world_model_args: list[str] = field(default_factory=list)
    verifier_args: list[str] = field(default_factory=list)
    eval_args: list[str] = field(default_factory=list)
    eval_name: str = "eval"
    eval_checkpoint: int = 0
    push_to_hub: bool = False
    hub_namespace: str | None = None
    bundle_dir: str = ""
    bundle_dtype: str = "float16"
    use_bundle: bool = False
    bundle_base: bool = True
    candidate_episodes: int = 30
    candidate_val_episodes: int = 10
    candidate_seed: int = 300010
    candidate_workers: int = 2
    latent_verifier_args: list[str] = field(default_factory=list)
    steered_candidate_episodes: int = 0
    latent_rounds: int = 2
    branch_world_model_steps: int = 0
    branch_world_model_args: list[str] = field(default_factory=list)
    eval_verifier: str = "progress"
    tactile_rollouts: int = 0
    tactile_steered_rollouts: int = 0
    tactile_seed: int = 500000
    tactile_world_model_steps: int = 0
    tactile_world_model_args: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.latent_rounds < 1:
            raise ValueError(f"latent_rounds must be at least 1, got {self.latent_rounds}")
        if self.eval_verifier not in ("progress", "latent"):
            raise ValueError(f"eval_verifier must be 'progress' or 'latent', got {self.eval_verifier!r}")
        for t in self.tasks:
            if t not in GOALS:
                raise ValueError(f"tasks: unknown task {t!r}; expected some of {list(GOALS)}")
        for s in self.stages:
            if s not in STAGES:
                raise ValueError(f"stages: unknown stage {s!r}; expected some of {list(STAGES)}")
        for m in self.methods:
            if m not in METHODS:
                raise ValueError(f"methods: unknown method {m!r}; expected some of {list(METHODS)}")
        if self.eval_checkpoint < 0:
            raise ValueError(
                f"eval_checkpoint must be 0 (the last) or a saved step, got {self.eval_checkpoint}"
            )
        if self.push_to_hub and not self.hub_namespace:
            raise ValueError("push_to_hub=true needs hub_namespace")


def require_part(path: Path, field: str, what: str, *stages: str) -> Path:
    """``path`` when it holds a saved part (a ``config.json``); else an error naming the config field that
    needs it and the stages that make it."""
    if not (path / "config.json").is_file():
        names = " and ".join(f"'{s}'" for s in stages)
        plural = "s" if len(stages) > 1 else ""
        raise FileNotFoundError(f"{field}: no {what} at {path} (run the {names} stage{plural} first)")
    return path


def _bin(name: str) -> str:
    """A console script of this environment (falls back to PATH)."""
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else (shutil.which(name) or name)


def run(cmd: list[str], log: Path, cwd: Path = REPO_ROOT, num_threads: int = 0) -> None:
    """Run a stage command, appending its output to ``log``; raise with the log's tail on failure."""
    log.parent.mkdir(parents=True, exist_ok=True)
    logger.info("$ %s", shlex.join(cmd))
    env = {**os.environ, "HF_HUB_OFFLINE": os.environ.get("HF_HUB_OFFLINE", "1")}
    env.setdefault("MUJOCO_GL", "egl")
    if num_threads > 0:
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(num_threads)
    with open(log, "a") as f:
        f.write(f"$ {shlex.join(cmd)}\n")
        f.flush()
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=cwd, env=env)
    if proc.returncode:
        tail = log.read_text().splitlines()[-25:]
        raise RuntimeError(f"stage command failed ({proc.returncode}): {shlex.join(cmd)}\n" + "\n".join(tail))


class TaskRun:
    """Paths and stage implementations of one task."""

    def run(self, cmd: list[str], log_name: str) -> None:
        run(cmd, self.logs / log_name, num_threads=self.cfg.num_threads)

    def __init__(self, cfg: ExperimentConfig, task: str) -> None:
        self.cfg, self.task = cfg, task
        self.dir = Path(cfg.root).resolve() / task  # stage commands run in the repository root
        self.demos = self.dir / "demos"
        self.with_rollouts = cfg.rollout_checkpoints > 0 and cfg.rollouts_per_checkpoint > 0
        self.wm_data = self.dir / "wm_data" if self.with_rollouts else self.demos
        self.wm_repo = self.repo("wm_data" if self.with_rollouts else "demos")
        # models trained on the demonstrations alone live beside those trained on demos + rollouts, so
        # adding rollouts trains new models instead of resuming (or reusing) the demo-trained ones
        suffix = "" if self.with_rollouts else "_demos"
        self.world_models = self.dir / f"world_model{suffix}"
        self.verifiers = self.dir / f"verifiers{suffix}"  # logs are named after these folders too
        self.logs = self.dir / "logs"

    # --- helpers ----------------------------------------------------------------------------------
    def repo(self, what: str) -> str:
        return f"{self.cfg.hub_namespace or 'local'}/vital-sim-{self.task}-{what}"

    def base_dir(self, variant: str = "base") -> Path:
        return self.dir / ("base_policy" if variant == "base" else "base_policy_vt")

    def base_checkpoint(self, variant: str = "base") -> Path:
        return self.base_dir(variant) / "checkpoints" / "last" / "pretrained_model"

    def eval_checkpoint(self, variant: str = "base") -> Path:
        """The checkpoint of ``variant``'s base policy the ``eval`` stage steers (``eval_checkpoint``)."""
        if not self.cfg.eval_checkpoint:
            return self.base_checkpoint(variant)
        saved = self.base_dir(variant) / "checkpoints"
        path = saved / f"{self.cfg.eval_checkpoint:06d}" / "pretrained_model"
        if not path.is_dir():
            steps = sorted(int(d.name) for d in saved.glob("[0-9]*") if d.name.isdigit())
            raise FileNotFoundError(
                f"eval_checkpoint={self.cfg.eval_checkpoint}: no {variant} checkpoint at {path} "
                f"(saved steps: {steps or 'none'})"
            )
        return path

    def world_model(self, name: str = "joint") -> Path:
        return self.world_models / name / "pretrained_model"

    def cache_dir(self, name: str) -> Path:
        """Latent cache of one world-model variant (variants see different camera sets)."""
        return self.wm_data / "vital_cache" / name

    def verifier(self, kind: str) -> Path:
        return self.verifiers / kind

    def phase_plan(self) -> Path:
        return REPO_ROOT / "configs" / "phase_plans" / f"{self.task}.yaml"

    def bundle(self) -> Path:
        return Path(self.cfg.bundle_dir).resolve() / self.task if self.cfg.bundle_dir else self.dir / "bundle"

    @staticmethod
    def dataset_done(root: Path, episodes: int) -> bool:
        info = root / "meta" / "info.json"
        return info.is_file() and json.loads(info.read_text()).get("total_episodes", 0) >= episodes

    def record(self, root: Path, episodes: int, seed: int, policy: Path | None = None) -> None:
        if self.dataset_done(root, episodes):
            return
        cmd = [
            _bin("lerobot-vital-record-sim"),
            f"--task={self.task}",
            f"--num_episodes={episodes}",
            f"--image_size={self.cfg.image_size}",
            f"--root={root}",
            f"--repo_id={self.repo(root.name)}",
            f"--seed={seed}",
            f"--push_to_hub={str(self.cfg.push_to_hub).lower()}",
        ]
        if policy is not None:
            cmd += [f"--policy_path={policy}", f"--policy_device={self.cfg.device}"]
        self.run(cmd, f"{root.name}.log")

    # --- stages -----------------------------------------------------------------------------------
    def stage_demos(self) -> None:
        self.record(self.demos, self.cfg.num_demos, seed=0)

    def _train_base(self, variant: str) -> None:
        out = self.base_dir(variant)
        done = out / "checkpoints" / f"{self.cfg.base_steps:06d}"
        if done.exists():
            return
        log = f"{out.name}.log"
        last = self.base_checkpoint(variant)
        if last.exists():  # resume from the last complete checkpoint
            # --steps overrides the saved schedule, so raising base_steps extends a finished run
            cmd = [
                _bin("lerobot-train"),
                f"--config_path={last / 'train_config.json'}",
                "--resume=true",
                f"--steps={self.cfg.base_steps}",
            ]
        else:
            if out.exists():  # started but never reached a checkpoint: nothing to keep
                shutil.rmtree(out)
            cmd = [
                _bin("lerobot-train"),
                *lerobot_train_policy_args(self.cfg.image_size, visuo_tactile=variant == "base_vt"),
                f"--policy.device={self.cfg.device}",
                f"--dataset.repo_id={self.repo('demos')}",
                f"--dataset.root={self.demos}",
                f"--output_dir={out}",
                f"--steps={self.cfg.base_steps}",
                f"--batch_size={self.cfg.base_batch_size}",
                f"--save_freq={self.cfg.base_save_freq}",
                "--log_freq=50",
                "--num_workers=1",
                "--wandb.enable=false",
                "--seed=1000",
                *self.cfg.base_args,
            ]
            if self.cfg.push_to_hub:
                cmd += ["--policy.push_to_hub=true", f"--policy.repo_id={self.repo(out.name)}"]
        self.run(cmd, log)

    def stage_base(self) -> None:
        self._train_base("base")

    def stage_base_vt(self) -> None:
        self._train_base("base_vt")

    def checkpoints(self) -> list[Path]:
        ckpt_root = self.base_dir() / "checkpoints"
        steps = sorted(p for p in ckpt_root.iterdir() if p.name.isdigit()) if ckpt_root.exists() else []
        if not steps:
            raise FileNotFoundError(
                f"no base-policy checkpoints under {ckpt_root}: run the 'base' stage first"
            )
        if self.cfg.rollout_steps:
            by_step = {int(p.name): p for p in steps}
            missing = [s for s in self.cfg.rollout_steps if s not in by_step]
            if missing:
                raise FileNotFoundError(
                    f"rollout_steps {missing} have no checkpoint under {ckpt_root} "
                    f"(found steps {sorted(by_step)})"
                )
            return list(dict.fromkeys(by_step[s] for s in self.cfg.rollout_steps))
        k = min(self.cfg.rollout_checkpoints, len(steps))
        picks = [steps[round(i * (len(steps) - 1) / max(k - 1, 1))] for i in range(k)]
        return list(dict.fromkeys(picks))

    def rollout_roots(self) -> list[Path]:
        return [self.dir / "rollouts" / f"step_{c.name}" for c in self.checkpoints()]

    def stage_rollouts(self) -> None:
        if not self.with_rollouts:
            return
        for i, (ckpt, root) in enumerate(zip(self.checkpoints(), self.rollout_roots(), strict=True)):
            self.record(
                root,
                self.cfg.rollouts_per_checkpoint,
                seed=10_000 * (i + 1),
                policy=ckpt / "pretrained_model",
            )

    def merge(self, sources: list[Path], target: Path, what: str) -> None:
        """Merge the recorded ``sources`` into ``target`` (repo ``what``) unless it holds all their episodes."""
        from lerobot_vital.experiment.datasets import merge_datasets

        total = sum(json.loads((s / "meta" / "info.json").read_text())["total_episodes"] for s in sources)
        if not self.dataset_done(target, total):
            merge_datasets(sources, target, self.repo(what))

    def stage_wm_data(self) -> None:
        if self.with_rollouts:
            self.merge([self.demos, *self.rollout_roots()], self.wm_data, "wm_data")

    def _train_world_model(self, config: str, name: str) -> None:
        if (self.world_model(name) / "config.json").is_file():
            return
        self.run(
            [
                _bin("lerobot-vital-train-world-model"),
                f"--config_path={config}",
                f"--dataset_root={self.wm_data}",
                f"--repo_id={self.wm_repo}",
                f"--output_dir={self.world_models / name}",
                f"--cache.cache_dir={self.cache_dir(name)}",
                f"--push_to_hub={str(self.cfg.push_to_hub).lower()}",
                *([f"--hub_repo_id={self.repo('world-model-' + name)}"] if self.cfg.push_to_hub else []),
                *self.cfg.world_model_args,
            ],
            f"{self.world_models.name}_{name}.log",
        )

    def stage_world_model(self) -> None:
        self._train_world_model(self.cfg.world_model_config, "joint")

    def stage_ablations(self) -> None:
        for config in self.cfg.world_model_ablations:
            self._train_world_model(config, Path(config).stem.removeprefix("sim_"))

    def stage_verifiers(self) -> None:
        if (self.verifier("visual") / "config.json").is_file() and (
            self.verifier("tactile") / "config.json"
        ).is_file():
            return
        self.run(
            [
                _bin("lerobot-vital-train-verifiers"),
                f"--dataset_root={self.wm_data}",
                f"--repo_id={self.wm_repo}",
                f"--world_model={self.world_model()}",
                f"--output_dir={self.verifiers}",
                f"--device={self.cfg.device}",
                *self.cfg.verifier_args,
            ],
            f"{self.verifiers.name}.log",
        )

    def stage_eval_models(self) -> None:
        wm_eval = self.world_models / "eval"
        for name in ["joint", *[Path(c).stem.removeprefix("sim_") for c in self.cfg.world_model_ablations]]:
            out = wm_eval / name
            if (out / "metrics.json").is_file() or not (self.world_model(name) / "config.json").is_file():
                continue
            self.run(
                [
                    _bin("lerobot-vital-eval-world-model"),
                    f"--model_path={self.world_model(name)}",
                    f"--dataset_root={self.wm_data}",
                    f"--repo_id={self.wm_repo}",
                    f"--output_dir={out}",
                    f"--cache.cache_dir={self.cache_dir(name)}",
                ],
                f"eval_{self.world_models.name}_{name}.log",
            )
        out = self.verifiers / "eval"
        if not (out / "preference_accuracy.json").is_file():
            self.run(
                [
                    _bin("lerobot-vital-eval-verifiers"),
                    f"--visual={self.verifier('visual')}",
                    f"--tactile={self.verifier('tactile')}",
                    f"--world_model={self.world_model()}",
                    f"--dataset_root={self.wm_data}",
                    f"--repo_id={self.wm_repo}",
                    f"--output_dir={out}",
                    f"--phase_plans=[{self.phase_plan()}]",
                ],
                f"eval_{self.verifiers.name}.log",
            )

    def stage_bundle(self) -> None:
        from lerobot_vital.experiment.bundle import write_bundle

        out = self.bundle()
        if (out / "config.json").is_file():
            return
        write_bundle(
            out,
            base_policy_path=self.base_checkpoint(),
            world_model_path=self.world_model(),
            visual_verifier_path=self.verifier("visual"),
            tactile_verifier_path=self.verifier("tactile"),
            phase_plan_path=self.phase_plan(),
            dtype=self.cfg.bundle_dtype,
            num_candidates=self.cfg.num_candidates,
        )
        logger.info("[%s] bundle written to %s", self.task, out)

    def candidate_dir(self, split: str) -> Path:
        """Candidate sets recorded with the bundle (``train``, ``val`` or a :meth:`steered_split`)."""
        return self.dir / "candidates" / split

    def latent_rounds(self) -> int:
        return self.cfg.latent_rounds if self.cfg.steered_candidate_episodes > 0 else 1

    def latent_verifier(self, round: int | None = None) -> Path:
        """The latent progress head of ``round`` (1, or r > 1 with the sets steered by the heads before
        it); None: the last round's, the one ``bundle_latent`` ships and ``eval_verifier=latent``
        evaluates."""
        round = self.latent_rounds() if round is None else round
        return self.dir / ("latent_verifier" if round == 1 else f"latent_verifier_{round}") / "verifier"

    @staticmethod
    def steered_split(head: int) -> str:
        """The candidate sets of the episodes ViTaL steered with latent head ``head``."""
        return "steered" if head == 1 else f"steered_{head}"

    def record_candidates(self, split: str, seed: int, episodes: int, *extra: str) -> None:
        """Candidate sets of ``episodes`` episodes from ``seed`` into :meth:`candidate_dir` (``split``),
        unless that many are there; resumable, the recorder skips the episodes it has written."""
        out = self.candidate_dir(split)
        if episodes <= 0 or len(list(out.glob("seed_*[0-9].npz"))) >= episodes:
            return
        self.run(
            [
                _bin("lerobot-vital-record-candidates"),
                f"--policy_path={self.bundle()}",
                f"--output_dir={out}",
                f"--task={self.task}",
                f"--num_episodes={episodes}",
                f"--seed={seed}",
                f"--workers={self.cfg.candidate_workers}",
                *extra,
            ],
            f"candidates_{split}.log",
        )

    def stage_candidates(self) -> None:
        cfg = self.cfg
        self.record_candidates("val", cfg.candidate_seed, cfg.candidate_val_episodes)
        self.record_candidates(
            "train", cfg.candidate_seed + cfg.candidate_val_episodes, cfg.candidate_episodes
        )

    def branch_world_model(self) -> Path | None:
        """The world model trained on the candidates' branches; None unless the config asks for one."""
        if self.cfg.branch_world_model_steps <= 0:
            return None
        return self.dir / "world_model_branches" / "pretrained_model"

    def train_branch_world_model(self, candidates: list[Path]) -> None:
        from lerobot_vital.experiment.bundle import replace_part

        out = self.branch_world_model()
        if not (out / "config.json").is_file():
            # the world model the bundle stage shipped (kept in the root), not a bundle part replaced before
            own = self.world_model()
            source = own if (own / "config.json").is_file() else self.bundle() / "world_model"
            self.run(
                [
                    _bin("lerobot-vital-train-world-model"),
                    f"--config_path={self.cfg.world_model_config}",
                    f"--dataset_root={self.wm_data}",
                    f"--repo_id={self.wm_repo}",
                    f"--init_from={source}",
                    f"--branches=[{','.join(str(c) for c in candidates)}]",
                    f"--dynamics.steps={self.cfg.branch_world_model_steps}",
                    f"--output_dir={out.parent}",
                    f"--cache.cache_dir={self.cache_dir('joint')}",
                    f"--push_to_hub={str(self.cfg.push_to_hub).lower()}",
                    *([f"--hub_repo_id={self.repo('world-model-branches')}"] if self.cfg.push_to_hub else []),
                    *self.cfg.branch_world_model_args,
                ],
                f"{out.parent.name}.log",
            )
        require_part(out, "branch_world_model_steps", "world model on the branches", "latent_verifier")
        if replace_part(self.bundle(), "world_model", out):
            logger.info("[%s] %s now imagines with %s", self.task, self.bundle(), out)

    def stage_latent_verifier(self) -> None:
        cfg = self.cfg
        sets = [self.candidate_dir("train")]
        if self.branch_world_model() is not None:
            self.train_branch_world_model(list(sets))
        self.train_latent_verifier(1, list(sets))
        seed = cfg.candidate_seed + cfg.candidate_val_episodes + cfg.candidate_episodes
        for round in range(2, self.latent_rounds() + 1):
            # the states ViTaL reaches steering with the last head, executed and labelled
            split = self.steered_split(round - 1)
            self.record_candidates(
                split,
                seed,
                cfg.steered_candidate_episodes,
                "--scorer=steered",
                "--edit=true",
                f"--visual_verifier={self.latent_verifier(round - 1)}",
            )
            sets.append(self.candidate_dir(split))
            seed += cfg.steered_candidate_episodes
            self.train_latent_verifier(round, list(sets))

    def train_latent_verifier(self, round: int, candidates: list[Path]) -> None:
        out = self.latent_verifier(round)
        if (out / "config.json").is_file():
            return
        cmd = [
            _bin("lerobot-vital-train-latent-verifier"),
            f"--policy_path={self.bundle()}",
            f"--task={self.task}",
            f"--candidates=[{','.join(str(c) for c in candidates)}]",
            f"--output_dir={out.parent}",
        ]
        previous = self.latent_verifier(round - 1).parent if round > 1 else None
        if previous is not None and (previous / "imagined").is_dir():
            # the earlier round imagined most of these files already, with the same bundle and seeds
            cmd.append(f"--imagined_from=[{previous}]")
        if self.cfg.candidate_val_episodes > 0:
            cmd.append(f"--val_candidates=[{self.candidate_dir('val')}]")
        if self.cfg.push_to_hub:
            cmd.append(
                f"--repo_id={self.repo('latent-verifier' if round == 1 else f'latent-verifier-{round}')}"
            )
        self.run([*cmd, *self.cfg.latent_verifier_args], f"{out.parent.name}.log")

    def stage_bundle_latent(self) -> None:
        from lerobot_vital.experiment.bundle import replace_part

        require_part(
            self.latent_verifier(), "bundle_latent", "latent verifier", "candidates", "latent_verifier"
        )
        if replace_part(self.bundle(), "visual_verifier", self.latent_verifier()):
            logger.info("[%s] %s now steers with %s", self.task, self.bundle(), self.latent_verifier())

    def tactile_head(self) -> Path | None:
        """The ``tactile_head`` stage's tactile verifier; None when the config asks for no rollouts."""
        if self.cfg.tactile_rollouts <= 0 and self.cfg.tactile_steered_rollouts <= 0:
            return None
        return self.dir / "verifiers_tactile" / "tactile"

    def tactile_world_model(self) -> Path | None:
        """The ``tactile_head`` stage's world model for the tactile stage; None unless the config asks."""
        if self.tactile_head() is None or self.cfg.tactile_world_model_steps <= 0:
            return None
        return self.dir / "tactile_world_model" / "pretrained_model"

    def stage_tactile_head(self) -> None:
        from lerobot_vital.experiment.bundle import replace_part

        cfg, head = self.cfg, self.tactile_head()
        if head is None:
            return
        require_part(self.bundle(), "tactile_head", "steered-policy bundle", "bundle")
        sources = [self.demos]
        for root, episodes, seed, policy in (
            (
                self.dir / "tactile_rollouts",
                cfg.tactile_rollouts,
                cfg.tactile_seed,
                self.bundle() / "base_policy",
            ),
            (
                self.dir / "tactile_rollouts_steered",
                cfg.tactile_steered_rollouts,
                cfg.tactile_seed + 10_000,
                self.bundle(),
            ),
        ):
            if episodes > 0:
                self.record(root, episodes, seed=seed, policy=policy)
                sources.append(root)
        data = self.dir / "tactile_data"
        self.merge(sources, data, "tactile-data")
        tactile_wm = self.tactile_world_model()
        if tactile_wm is not None and not (tactile_wm / "config.json").is_file():
            self.run(
                [
                    _bin("lerobot-vital-train-world-model"),
                    f"--config_path={cfg.world_model_config}",
                    f"--dataset_root={data}",
                    f"--repo_id={self.repo('tactile-data')}",
                    f"--init_from={self.bundle() / 'world_model'}",
                    f"--dynamics.steps={cfg.tactile_world_model_steps}",
                    f"--output_dir={tactile_wm.parent}",
                    f"--push_to_hub={str(cfg.push_to_hub).lower()}",
                    *([f"--hub_repo_id={self.repo('tactile-world-model')}"] if cfg.push_to_hub else []),
                    *cfg.tactile_world_model_args,
                ],
                f"{tactile_wm.parent.name}.log",
            )
        if not (head / "config.json").is_file():
            self.run(
                [
                    _bin("lerobot-vital-train-verifiers"),
                    f"--dataset_root={data}",
                    f"--repo_id={self.repo('tactile-data')}",
                    f"--world_model={tactile_wm or self.bundle() / 'world_model'}",
                    f"--output_dir={head.parent}",
                    f"--device={cfg.device}",
                    "--progress.enabled=false",
                    *([f"--tactile_repo_id={self.repo('tactile-verifier')}"] if cfg.push_to_hub else []),
                    *cfg.verifier_args,
                ],
                f"{head.parent.name}.log",
            )
        parts = [("tactile_verifier", head, None)]
        if tactile_wm is not None:
            parts.append(("tactile_world_model", tactile_wm, "tactile_world_model_path"))
        for part, source, field_name in parts:
            if replace_part(self.bundle(), part, source, config_field=field_name):
                logger.info("[%s] %s now steers with %s", self.task, self.bundle(), source)

    def method_dir(self, method: str) -> Path:
        """Evaluations of one method, one folder per goal (``<root>/<task>/<eval_name>/<method>``)."""
        step = self.cfg.eval_checkpoint
        return self.dir / (f"{self.cfg.eval_name}_{step:06d}" if step else self.cfg.eval_name) / method

    def eval_dir(self, method: str, goal: str) -> Path:
        return self.method_dir(method) / goal

    def bundle_config(self) -> dict:
        """The bundle's saved steered-policy config (``config.json``), refused by name when it is missing."""
        bundle = require_part(self.bundle(), "use_bundle", "steered-policy bundle", "bundle")
        return json.loads((bundle / "config.json").read_text())

    def steering_parts(self) -> dict[str, str]:
        """The ``--policy.<field>`` component paths of a steered evaluation, the base policy aside: with
        ``use_bundle`` the bundle's, as its config names them; else the trained world model, verifiers and
        the task's phase plan."""
        if self.cfg.use_bundle:
            from lerobot_vital.policies.vital_steered.modeling_vital_steered import (
                PATH_FIELDS,
                resolve_component_paths,
            )

            saved = self.bundle_config()
            paths = {f: saved.get(f) for f in PATH_FIELDS if f != "base_policy_path"}
            return {f: v for f, v in resolve_component_paths(paths, self.bundle()).items() if v}
        return {
            "phase_plan_path": str(self.phase_plan()),
            "world_model_path": str(self.world_model()),
            "visual_verifier_path": str(self.verifier("visual")),
            "tactile_verifier_path": str(self.verifier("tactile")),
        }

    def bundle_settings(self) -> list[str]:
        """With ``use_bundle``, the bundle's steering settings (``edit_steps``, ``guidance_scale``, ...) as
        ``--policy.<field>`` arguments, for a base policy steered with its parts as the bundle steers its
        own; the method's mode, lookahead and candidates stay the pipeline's, and ``eval_args`` come after."""
        if not self.cfg.use_bundle:
            return []
        from lerobot_vital.policies.vital_steered.configuration_vital_steered import steering_settings

        settings = steering_settings(self.bundle_config())
        return [
            f"--policy.{f}={str(v).lower() if isinstance(v, bool) else v}"
            for f, v in settings.items()
            if f not in ("mode", "lookahead_horizon", "num_candidates")
        ]

    def lookahead_needed(self) -> tuple[int, Path] | None:
        """The lookahead (steps) the evaluations' visual verifier reads, and its folder, where it is a
        latent head on the world model's last chunks and no ``eval_args`` entry names another verifier;
        None otherwise."""
        if any(a.startswith("--policy.visual_verifier_path") for a in self.cfg.eval_args):
            return None
        parts = self.steering_parts()
        if self.cfg.eval_verifier == "latent":
            parts["visual_verifier_path"] = str(self.latent_verifier())
        if "visual_verifier_path" not in parts or "world_model_path" not in parts:
            return None
        verifier = Path(parts["visual_verifier_path"])
        head = maybe_json(verifier / "config.json")
        wm = maybe_json(Path(parts["world_model_path"]) / "config.json")
        if head is None or wm is None or "num_chunks" not in head or "block_size" not in wm:
            return None
        from lerobot_vital.policies.vital_steered.modeling_vital_steered import lookahead_reads

        return lookahead_reads(head["num_chunks"], wm["block_size"]), verifier

    def stage_eval(self) -> None:
        from lerobot_vital.steering.steerer import VISUAL_MODES

        jobs: list[tuple[list[str], str]] = []
        if self.cfg.use_bundle:
            require_part(self.bundle(), "use_bundle", "steered-policy bundle", "bundle")
        needed = self.lookahead_needed()
        for method in self.cfg.methods:
            mode, horizon, variant = METHODS[method]
            if not self.whole_bundle(variant) and not self.base_checkpoint(variant).exists():
                # nothing trained yet: the method waits for its stage (a missing eval_checkpoint is an error)
                logger.warning(
                    "skipping %s on %s: no %s checkpoint at %s (run the '%s' stage)",
                    method,
                    self.task,
                    variant,
                    self.base_checkpoint(variant),
                    variant,
                )
                continue
            if needed is not None and mode in VISUAL_MODES and horizon < needed[0]:
                logger.warning(
                    "skipping %s on %s: its visual verifier %s reads a %d-step lookahead, the method imagines "
                    "%d; name a frame verifier for it with --eval_args='[--policy.visual_verifier_path=<dir>]'",
                    method,
                    self.task,
                    needed[1],
                    needed[0],
                    horizon,
                )
                continue
            for goal in GOALS[self.task]:
                out = self.eval_dir(method, goal)
                if (out / "eval_info.json").is_file():
                    continue
                if out.exists():
                    shutil.rmtree(out)  # an interrupted evaluation: redo it whole
                out.parent.mkdir(parents=True, exist_ok=True)
                jobs.append((self.eval_command(method, goal, out), f"eval_{method}_{goal}.log"))
        self.run_parallel(jobs, self.cfg.eval_jobs)

    def run_parallel(self, jobs: list[tuple[list[str], str]], workers: int) -> None:
        """Run independent stage commands, ``workers`` at a time; every job runs even if one fails.

        With more than one worker and ``num_threads`` unset, each job gets an equal share of the cores.
        """
        if workers <= 1 or len(jobs) <= 1:
            for cmd, log in jobs:
                self.run(cmd, log)
            return
        from concurrent.futures import ThreadPoolExecutor

        threads = self.cfg.num_threads or max(1, (os.cpu_count() or 1) // workers)
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(run, cmd, self.logs / log, num_threads=threads) for cmd, log in jobs]
        errors = [f.exception() for f in futures if f.exception() is not None]
        if errors:
            raise errors[0]

    def whole_bundle(self, variant: str) -> bool:
        """Whether an evaluation of a method on ``variant``'s base policy loads the bundle whole (its own,
        vision-only base)."""
        return self.cfg.use_bundle and variant == "base" and self.cfg.bundle_base

    def eval_command(self, method: str, goal: str, out: Path) -> list[str]:
        mode, horizon, variant = METHODS[method]
        if self.whole_bundle(variant):
            policy = [f"--policy.path={self.bundle()}"]
        else:
            # a base policy trained here, steered by the trained models or (use_bundle: the visuo-tactile base
            # of App. G) by the bundle's
            parts = self.steering_parts()
            policy = [
                "--policy.type=vital_steered",
                f"--policy.base_policy_path={self.eval_checkpoint(variant)}",
            ]
            if plan := parts.pop("phase_plan_path", None):
                policy.append(f"--policy.phase_plan_path={plan}")
            if mode != "base":
                policy += [f"--policy.{f}={v}" for f, v in parts.items()]
                policy += self.bundle_settings()
        if self.cfg.eval_verifier == "latent" and mode != "base":
            latent = require_part(
                self.latent_verifier(),
                "eval_verifier=latent",
                "latent verifier",
                "candidates",
                "latent_verifier",
            )
            policy.append(f"--policy.visual_verifier_path={latent}")
        head = self.tactile_head()
        if head is not None and mode != "base" and not self.cfg.use_bundle:
            require_part(head, "tactile_rollouts", "tactile head", "tactile_head")
            policy.append(f"--policy.tactile_verifier_path={head}")
            wm = self.tactile_world_model()
            if wm is not None:
                require_part(wm, "tactile_world_model_steps", "tactile world model", "tactile_head")
                policy.append(f"--policy.tactile_world_model_path={wm}")
        cmd = [
            _bin("lerobot-eval"),
            *policy,
            f"--policy.mode={mode}",
            f"--policy.lookahead_horizon={horizon}",
            f"--policy.num_candidates={self.cfg.num_candidates}",
            f"--policy.trace_path={out}.trace.jsonl",
            f"--policy.device={self.cfg.device}",
            "--policy.push_to_hub=false",
            "--env.type=vital_sim",
            f"--env.task={self.task}",
            f"--env.goal={goal}",
            f"--env.image_size={self.cfg.image_size}",
            f"--env.episode_log={out}.episodes.jsonl",
            f"--eval.n_episodes={self.cfg.trials_per_goal}",
            "--eval.batch_size=1",
            f"--seed={self.cfg.eval_seed}",
            f"--output_dir={out}",
            *self.cfg.eval_args,
        ]
        return cmd


def run_experiment(cfg: ExperimentConfig) -> None:
    """Run the requested stages for every task, in pipeline order; ``report`` runs once at the end."""
    for task in cfg.tasks:
        tr = TaskRun(cfg, task)
        for stage in STAGES:
            if stage in cfg.stages and stage != "report":
                logger.info("[%s] stage %s", task, stage)
                getattr(tr, f"stage_{stage}")()
    if "report" in cfg.stages:
        from lerobot_vital.experiment.report import write_report

        write_report(cfg)
