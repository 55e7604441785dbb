"""Record candidate sets on the simulated benchmark: what a steering step chooses between, labelled by the simulator.

Runs whole episodes of a steered policy in visual-lookahead mode. At every steering step each of its N
candidates is executed for real over the lookahead from the same state (the env is rebuilt by a seeded
reset and a replay), and its real final frames (every camera), the world model's imagined ones, its
real goal progress and its branch (the executed actions and the real observations the world model needs
to imagine it again or to train on it) are kept (:mod:`lerobot_vital.verifiers.candidates`). The anchor that the episode goes on
with is picked by ``scorer``: ``progress`` (the simulator's progress at the end of the lookahead) visits
the states a good steering reaches, which is where a verifier has to tell the candidates apart;
``steered`` (with ``--edit=true``: ViTaL) goes on with the steered policy's own pick, the states it visits
with the verifier it has.

The progress model trains on such sets with a ranking loss (``lerobot-vital-train-verifiers
--progress.candidates='[<output_dir>]'``), and ``benchmarks/bench_verifier_ranking.py`` scores verifiers on
them. Keep their seeds apart from the evaluations' (lerobot-eval uses 100000+, the branch-and-compare
benchmarks 200000+). One file per episode (``seed_<seed>.npz``, with its outcome beside it in
``seed_<seed>.json`` and all outcomes in ``episodes.jsonl``): an interrupted run resumes with the
episodes it has not written.

    lerobot-vital-record-candidates --policy_path=checkpoints/vital_sim/wipe \\
        --output_dir=outputs/vital_sim/wipe/candidates --num_episodes=20 --seed=300000 --workers=2
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path

import draccus

from lerobot_vital.scripts._cli import run_cli

logger = logging.getLogger(__name__)


@dataclass
class RecordCandidatesConfig:
    """Args:
    policy_path: a ``vital_steered`` policy directory (its base policy samples the candidates, its world
        model imagines them, its visual verifier breaks the ``progress`` scorer's ties).
    output_dir: where the per-episode ``seed_<seed>.npz`` files, their ``seed_<seed>.json`` outcomes and
        ``episodes.jsonl`` go.
    task: benchmark task; episodes alternate its two goals.
    num_episodes: episodes, with env seeds ``seed`` .. ``seed + num_episodes - 1``.
    scorer: how the anchor that is executed is picked: ``progress``, ``verifier`` (its real-frame score) or
        ``steered`` (the steered policy's own pick from its imagination: the states it visits itself).
    edit: apply the policy's tactile edit to the anchor (ViTaL), as the steered policy would.
    episode_length: step limit; None uses the task's.
    workers: episodes recorded in parallel processes.
    torch_threads: torch threads per process.
    world_model, visual_verifier, tactile_verifier: replace the policy's components (paths).
    verifier_camera: replace the camera its visual verifier scores.
    lookahead_noise: replace the policy's ``lookahead_noise`` (``independent`` or ``shared``).
    lookahead_actions: replace the policy's ``lookahead_actions`` (``requery`` or ``planned``).
    lookahead_draws: replace the policy's ``lookahead_draws``.
    sampling_eta: replace the policy's ``sampling_eta`` (stochastic DDIM updates for the candidates).
    noise_scale: replace the policy's ``noise_scale`` (the candidates' initial noise standard deviation).
    execute_steps: replace the policy's ``execute_steps``: the episode runs that many of the anchor's
        actions before it steers again, while every candidate's branch still executes the whole lookahead
        (what the world model imagines).
    """

    policy_path: str = "checkpoints/vital_sim/wipe"
    output_dir: str = ""
    task: str = "wipe"
    num_episodes: int = 20
    seed: int = 300000
    scorer: str = "progress"
    edit: bool = False
    episode_length: int | None = None
    workers: int = 1
    torch_threads: int = 1
    world_model: str | None = None
    visual_verifier: str | None = None
    tactile_verifier: str | None = None
    verifier_camera: str | None = None
    lookahead_noise: str | None = None
    lookahead_actions: str | None = None
    lookahead_draws: int | None = None
    sampling_eta: float | None = None
    noise_scale: float | None = None
    execute_steps: int | None = None

    def __post_init__(self) -> None:
        if not self.output_dir:
            raise ValueError("output_dir: give the directory for the candidate sets (--output_dir=...)")
        from lerobot_vital.experiment.diagnostics import EXECUTING_SCORERS

        if self.scorer not in EXECUTING_SCORERS:
            raise ValueError(
                f"scorer={self.scorer!r}: expected one of {EXECUTING_SCORERS} (the scorers that execute the "
                "candidates)"
            )
        if self.num_episodes < 1 or self.workers < 1:
            raise ValueError(f"num_episodes ({self.num_episodes}) and workers ({self.workers}) must be >= 1")
        if not (Path(self.policy_path) / "config.json").is_file():
            raise FileNotFoundError(
                f"policy_path {self.policy_path}: no config.json (not a policy directory)"
            )


def episode_file(output_dir: str | Path, seed: int) -> Path:
    return Path(output_dir) / f"seed_{seed}.npz"


def outcome_file(output_dir: str | Path, seed: int) -> Path:
    return Path(output_dir) / f"seed_{seed}.json"


_WORKER: dict = {}


def _init_worker(cfg: RecordCandidatesConfig) -> None:
    import torch

    from lerobot_vital.experiment.diagnostics import load_oracle

    torch.set_num_threads(cfg.torch_threads)
    policy, pre, post, env, branch_env = load_oracle(cfg, cfg.episode_length)
    _WORKER.update(cfg=cfg, policy=(policy, pre, post), envs=(env, branch_env))


def _record_episode(job: tuple[int, int]) -> dict:
    from lerobot_vital.envs.tasks import GOALS
    from lerobot_vital.experiment.diagnostics import oracle_episode
    from lerobot_vital.verifiers.candidates import CandidateSetWriter

    index, seed = job
    cfg, (policy, pre, post), (env, branch_env) = _WORKER["cfg"], _WORKER["policy"], _WORKER["envs"]
    goal = GOALS[cfg.task][index % 2]
    writer = CandidateSetWriter()
    policy.reseed(seed)  # the episode's noise draws do not depend on which episodes this worker ran before
    episode, _ = oracle_episode(
        env, branch_env, policy, pre, post, seed, goal, cfg.scorer, cfg.edit, candidate_sets=writer
    )
    outcome = {**episode, "candidate_sets": len(writer)}
    # the outcome goes down before the sets: a file that exists always has its outcome beside it
    sidecar = outcome_file(cfg.output_dir, seed)
    tmp = sidecar.with_name(sidecar.name + ".tmp")
    tmp.write_text(json.dumps(outcome))
    tmp.replace(sidecar)
    writer.build().save(episode_file(cfg.output_dir, seed))
    return outcome


def write_episode_log(output_dir: str | Path) -> list[dict]:
    """Rewrite ``episodes.jsonl`` (atomically) with the outcome of every episode whose sets are on disk, in
    seed order, from the outcome written beside each file (or, for files recorded without one, the
    log's own line). Returns the outcomes; a file with neither is named in a warning."""
    out = Path(output_dir)
    log = out / "episodes.jsonl"
    logged = {}
    if log.is_file():
        for line in log.read_text().splitlines():
            if line.strip():
                outcome = json.loads(line)
                logged[outcome["seed"]] = outcome
    files = {int(f.stem.split("_", 1)[1]): f for f in out.glob("seed_*[0-9].npz")}
    outcomes = []
    for seed, file in sorted(files.items()):
        sidecar = outcome_file(out, seed)
        if sidecar.is_file():
            outcomes.append(json.loads(sidecar.read_text()))
        elif seed in logged:
            outcomes.append(logged[seed])
        else:
            logger.warning(
                "%s: its episode's outcome was not kept (no %s, no line in %s)", file, sidecar.name, log
            )
    tmp = log.with_name(log.name + ".tmp")
    tmp.write_text("".join(json.dumps(o) + "\n" for o in outcomes))
    tmp.replace(log)
    return outcomes


def record_candidates(cfg: RecordCandidatesConfig) -> list[dict]:
    """Record the episodes not yet written; returns the outcomes of those recorded now."""
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [
        (i, cfg.seed + i) for i in range(cfg.num_episodes) if not episode_file(out, cfg.seed + i).is_file()
    ]
    if len(jobs) < cfg.num_episodes:
        logger.info("%d of %d episodes already in %s", cfg.num_episodes - len(jobs), cfg.num_episodes, out)
    write_episode_log(out)
    if not jobs:
        return []
    (out / "record_config.json").write_text(json.dumps(draccus.encode(cfg), indent=2))
    done = []
    ctx = mp.get_context("spawn")
    with ctx.Pool(min(cfg.workers, len(jobs)), initializer=_init_worker, initargs=(cfg,)) as pool:
        for episode in pool.imap_unordered(_record_episode, jobs):
            done.append(episode)
            write_episode_log(out)
            logger.info(
                "seed %d %s: %d candidate sets, success %s, progress %.2f (%d/%d)",
                episode["seed"],
                episode["goal"],
                episode["candidate_sets"],
                episode["is_success"],
                episode["progress"],
                len(done),
                len(jobs),
            )
    return done


def _main() -> None:
    record_candidates(draccus.parse(config_class=RecordCandidatesConfig))


def main() -> None:
    run_cli(_main, "lerobot-vital-record-candidates")


if __name__ == "__main__":
    main()
