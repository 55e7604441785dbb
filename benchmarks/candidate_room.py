"""How much room do a base policy's candidates leave the visual selection? Offline, on recorded candidate sets.

Reads directories written by ``lerobot-vital-record-candidates`` (per episode ``seed_<seed>.npz`` with every
steering step's candidates' real progress at the end of the lookahead, and ``episodes.jsonl`` with the
outcomes). With the simulator's progress picking the anchors (``--scorer=progress``) every step's choice is
already the best of the candidates, so a step where the candidates' progress spreads by less than
``--tolerance`` is one where no candidate does more than the least of them: on wiping, past the hold
progress (the eraser over the commanded marks), none erases more ink; on the pipette, from the tip over
the commanded cup (``--stage_margin`` 0 there), none puts more liquid in it. Reported per directory: completed
and visual successes, the task-stage steps (every candidate past the stage's start, the least short of its
end: see :data:`STAGES`), the share of
them with no room, the median spread, how far apart the candidates' lookaheads end (the mean distance
between two candidates' final tool positions, where the sets keep the final state), and for each episode
that failed on the commanded side the run of steps with no room that ended it (steering steps, each
``n_action_steps`` env steps). On the pipette also whether the executed steps start with the bulb held
(the finger width of the starting state at the bulb's, see :data:`HELD_WIDTH`, and its GelSight frame
touched): the stage steps that do, per episode how many steering steps the hold lasts from the first
stage step (the arrival over the cup), and the steps whose executed chunk loses the hold (held at its
start, not at the next step's): at how many of them some candidate would have kept it (its state after
the executed chunk, which the sets keep), and the mean share of candidates that would have. With
``--verifier``, a visual verifier's view of the hold: at every step that starts held and whose candidates
split into some that keep the bulb and some that lose it, how often its best-scored candidate keeps it,
on the real and on the imagined final frames, against the keepers' share (what a random pick gets); with
``--latent_verifier`` (and the ``--policy_path`` it is for) the same for a latent progress head, on the
candidates imagined again as that policy imagines them (``--imagined_cache``: its trainer's ``imagined/``,
whose held-out sets are the draw of ``--latent_seed`` 1). And whether the world model imagines the drop:
at the steps that start held and whose candidates split on holding at the end of the lookahead, how well
the touch of each candidate's final GelSight frame (its difference from the untouched one) separates those
that hold from those that dropped it (AUC): the real frame's, the recorded imagined one's and, with
``--world_model``, that world model's from the candidate's executed actions; beside them the lowest
gripper command among those actions, which is what lets the object go.

    python benchmarks/candidate_room.py --candidates <dir>,<dir> <dir> --names n10 n20 \\
        --out benchmarks/results/diagnostics/candidate_room_wipe.json
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from lerobot_vital.envs import scene
from lerobot_vital.envs.configuration_vital_sim import ACTION_NAMES
from lerobot_vital.experiment.diagnostics import goal_hold_progress, print_markdown_table, write_json
from lerobot_vital.experiment.report import PAIRED_KEYS, paired_differences, read_jsonl
from lerobot_vital.verifiers.candidates import candidate_files

#: the final state of each candidate's lookahead in a candidate set; its first three entries are the tool
#: position (m)
END_STATE = "end.observation.state"
#: per task, the default progress above its hold progress where the stage starts and the progress where it
#: is done: wiping's starts past the first ink (at the hold progress the eraser is over the marks and may not
#: have touched them) and ends with the task; the pipette's starts with the tip over the commanded cup
#: (progress exactly the hold progress until liquid flows into it) and ends with the transfer (0.5)
STAGES = {"wipe": (0.01, 1.0), "pipette": (0.0, 0.5)}
#: the state each executed step starts from; its last entry is the finger width (m)
START_STATE = "start.observation.state"
#: per task, the finger width (m) of a hold on its object, within :data:`HELD_TOLERANCE`: on the pipette the
#: pads on the bulb (measured 23.2-23.8 mm from the light hold to a 14 N squeeze); narrower, the bulb has
#: slipped out from between them (the tube is 10 mm wide) or the dropper has been let go
HELD_WIDTH = {"pipette": 2 * scene.BULB_HALF[1]}
HELD_TOLERANCE = 0.0015
#: the GelSight frame each executed step starts from; an empty gripper commanded near the bulb's width
#: sits there too, so a hold also needs the gel touched: its frame differs from the episode's first (open
#: gripper, nothing on the gel; the untouched rendering is identical frame to frame) by more than
#: :data:`GEL_TOUCHED` (mean absolute difference, 0-255 levels)
START_GEL = "start.observation.images.gelsight"
GEL_TOUCHED = 0.5
#: each candidate's state and GelSight frame after the executed chunk (n_action_steps), (steps, N, ...)
MID_STATE, MID_GEL = "mid.observation.state", "mid.observation.images.gelsight"
END_GEL, GEL_CAMERA = "end.observation.images.gelsight", "observation.images.gelsight"
#: the gripper command among the env's actions (-1 open, +1 closed)
GRIP = ACTION_NAMES.index("gripper")
#: what tells the candidates that still hold the object at the end of the lookahead from those that dropped
#: it (:func:`end_hold_touch`): the touch of the real and the recorded imagined final GelSight frame, the
#: touch of one imagined again from the executed actions (``--world_model``), the lowest gripper command
#: among those actions
HOLD_SIGNALS = ("real", "imagined", "executed", "grip_command")
#: the candidates' real and the world model's imagined final frames of a camera (steps, N, 3, H, W)
FINAL_FRAMES = {"real": "frames.{}", "imagined": "imagined.{}"}
#: the pipette's episode outcomes kept beside the paired ones: liquid put in the yellow or blue cup, spilled
LIQUID = ("transferred", "spilled")


def stage_bounds(task: str, stage_margin: float | None = None) -> tuple[float, float]:
    """(margin above the hold progress, progress where the stage is done) of ``task``; ``stage_margin``
    replaces the task's default margin in :data:`STAGES`."""
    margin, done = STAGES.get(task, (0.0, 1.0))
    return (margin if stage_margin is None else stage_margin), done


def held_steps(
    task: str, widths: np.ndarray, gel: np.ndarray, reference: np.ndarray | None = None
) -> np.ndarray | None:
    """(...) finger widths and (..., 3, H, W) GelSight frames -> whether each holds the task's object: the
    fingers at its width and the gel touched, against ``reference`` (3, H, W), an untouched frame (None:
    the first of ``gel``). None where :data:`HELD_WIDTH` has no width for ``task``."""
    if task not in HELD_WIDTH:
        return None
    widths, gel = np.asarray(widths, dtype=float), np.asarray(gel, dtype=float)
    if gel.ndim != widths.ndim + 3 or gel.shape[: widths.ndim] != widths.shape:
        raise ValueError(f"gel: expected {widths.shape} + (3, H, W) frames, got shape {gel.shape}")
    reference = gel.reshape(-1, *gel.shape[-3:])[0] if reference is None else reference
    touched = gel_touch(gel, reference) > GEL_TOUCHED
    return (np.abs(widths - HELD_WIDTH[task]) < HELD_TOLERANCE) & touched


def gel_touch(gel: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(..., 3, H, W) GelSight frames -> (...) their mean absolute difference from ``reference`` (3, H, W),
    an untouched frame, in image levels."""
    return np.abs(np.asarray(gel, dtype=float) - np.asarray(reference, dtype=float)).mean(axis=(-3, -2, -1))


def reimagined_gel(path: Path, world_model) -> np.ndarray:
    """(steps, N, 3, H, W) uint8: each candidate's final GelSight frame as ``world_model`` imagines it from the
    stored observation and the candidate's executed actions (the world model alone, no policy)."""
    import torch

    from lerobot_vital.experiment.diagnostics import reimagine
    from lerobot_vital.verifiers.candidates import CandidateSets

    with torch.no_grad():
        return reimagine(CandidateSets.load(path), world_model, [GEL_CAMERA])[GEL_CAMERA]


def separation_auc(score: np.ndarray, positive: np.ndarray) -> float:
    """The probability that a random positive scores above a random negative (ties count half)."""
    score, positive = np.asarray(score, dtype=float), np.asarray(positive, dtype=bool)
    pos, neg = score[positive], score[~positive]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    return float((pos[:, None] > neg[None]).mean() + 0.5 * (pos[:, None] == neg[None]).mean())


def split_steps(held: np.ndarray, outcome: np.ndarray) -> np.ndarray:
    """The steps that start held (``held`` (steps,)) whose candidates split on still holding (``outcome``
    (steps, N) bool): some keep the object, some lose it."""
    outcome = np.asarray(outcome, dtype=bool)
    return np.flatnonzero(np.asarray(held, dtype=bool) & outcome.any(axis=1) & ~outcome.all(axis=1))


def end_hold_touch(held: np.ndarray, held_end: np.ndarray, touches: dict[str, np.ndarray]) -> dict[str, list]:
    """The candidates of the steps that start held (``held`` (steps,)) and split on holding at the end of
    the lookahead (``held_end`` (steps, N)): ``held`` whether each still holds, and per source of final
    GelSight frames (``touches``: (steps, N) their :func:`gel_touch`) how touched its frame is. Whether the
    imagined gel tells the candidates that keep the object from those that drop it is whether the world
    model imagines the drop at all."""
    rows = split_steps(held, held_end)
    out = {"held": [bool(x) for i in rows for x in held_end[i]]}
    for source, t in touches.items():
        out[source] = [float(x) for i in rows for x in t[i]]
    return out


def verifier_hold_picks(
    held: np.ndarray, held_after: np.ndarray, scores: dict[str, np.ndarray]
) -> list[dict]:
    """At each step that starts held (``held`` (steps,)) whose candidates split on keeping the hold
    (``held_after`` (steps, N)): the keepers' share and, per source of a verifier's ``scores`` ((steps, N)
    each: of the real final frames, of the imagined ones), whether its best-scored candidate keeps it."""
    picks = []
    for i in split_steps(held, held_after):
        keep = np.asarray(held_after[i], dtype=bool)
        row = {"keepers_share": float(keep.mean())}
        for source, sc in scores.items():
            row[f"{source}_pick_keeps"] = bool(keep[int(np.argmax(sc[i]))])
        picks.append(row)
    return picks


#: a verifier's scores of one candidate file's candidates: (its path, the open ``.npz``) -> source ->
#: (steps, N), the sources of :data:`FINAL_FRAMES` it scores
SetScorer = Callable[[Path, "np.lib.npyio.NpzFile"], dict[str, np.ndarray]]


def frame_scorer(score: Callable[[np.ndarray, str], np.ndarray], camera: str) -> SetScorer:
    """A :data:`SetScorer` of a frame verifier ``score(frames (N, 3, H, W) uint8, text) -> (N,)`` on
    ``camera``'s real and imagined final frames."""

    def scores(path: Path, z) -> dict[str, np.ndarray]:
        out = {}
        for source, key in FINAL_FRAMES.items():
            if key.format(camera) not in z:
                raise KeyError(f"{path}: no {key.format(camera)!r} frames for --verifier")
            frames = z[key.format(camera)]
            out[source] = np.stack([score(f, str(t)) for f, t in zip(frames, z["text"], strict=True)])
        return out

    return scores


def leading_run(flags: np.ndarray) -> int:
    """How many of ``flags`` are true before the first false one."""
    flags = np.asarray(flags, dtype=bool)
    return int(flags.argmin()) if not flags.all() else len(flags)


def mean_pairwise_distance(points: np.ndarray) -> float:
    """(N, D) -> the mean Euclidean distance over the N * (N - 1) ordered pairs of distinct points."""
    n = len(points)
    if n < 2:
        return float("nan")
    distances = np.linalg.norm(points[:, None] - points[None], axis=-1)
    return float(distances.sum() / (n * (n - 1)))


def episode_room(
    progress: np.ndarray,
    hold: float,
    tolerance: float,
    end_positions: np.ndarray | None = None,
    done: float = 1.0,
    held: np.ndarray | None = None,
    held_after: np.ndarray | None = None,
) -> dict:
    """One episode's (steps, N) candidate progress -> its stage steps (every candidate at ``hold`` or
    above, the least below ``done``), those with no room, the spreads and the run of no-room steps at its
    end; with ``end_positions`` (steps, N, 3), also how far apart the candidates end at the stage steps (m,
    one mean pairwise distance per step); with ``held`` (steps,) bool, whether each executed step starts
    holding the object: the stage steps that do and the run of held steps from the first stage step; with
    ``held_after`` (steps, N) bool, whether each candidate still holds it after the executed chunk: at each
    step whose executed chunk loses the hold (held, the next step not), the share that would have kept it."""
    progress = np.asarray(progress, dtype=float)
    if progress.ndim != 2:
        raise ValueError(f"progress: expected (steps, candidates), got shape {progress.shape}")
    if end_positions is not None and np.shape(end_positions)[:2] != progress.shape:
        raise ValueError(
            f"end_positions: expected ({progress.shape[0]}, {progress.shape[1]}, 3), got "
            f"{np.shape(end_positions)}"
        )
    if held is not None and np.shape(held) != progress.shape[:1]:
        raise ValueError(f"held: expected ({progress.shape[0]},), got {np.shape(held)}")
    low = progress.min(axis=1)
    spread = progress.max(axis=1) - low
    stage = (low >= hold) & (low < done)
    no_room = stage & (spread < tolerance)
    final_run = leading_run(no_room[::-1])
    ends = (
        []
        if end_positions is None
        else [
            mean_pairwise_distance(np.asarray(end_positions[i], dtype=float)) for i in np.flatnonzero(stage)
        ]
    )
    room = {
        "stage_steps": int(stage.sum()),
        "no_room_steps": int(no_room.sum()),
        "spreads": spread[stage].tolist(),
        "end_distances": ends,
        "final_no_room_run": final_run,
    }
    if held is not None:
        held = np.asarray(held, dtype=bool)
        room["held_stage_steps"] = int((stage & held).sum())
        room["held_from_arrival"] = leading_run(held[np.argmax(stage) :]) if stage.any() else 0
        if held_after is not None:
            if np.shape(held_after) != progress.shape:
                raise ValueError(f"held_after: expected {progress.shape}, got {np.shape(held_after)}")
            lost = np.flatnonzero(held[:-1] & ~held[1:])
            room["kept_shares_at_losses"] = np.asarray(held_after, dtype=bool)[lost].mean(axis=1).tolist()
    return room


def directory_episodes(
    directory: Path,
    tolerance: float,
    stage_margin: float | None = None,
    verifier: SetScorer | None = None,
    world_model=None,
) -> tuple[str, int, list[dict]]:
    """(task, N, per-episode room) of one ``lerobot-vital-record-candidates`` output directory; the stage
    starts ``stage_margin`` above the task's hold progress (None: the task's default in :data:`STAGES`);
    ``verifier`` adds :func:`verifier_hold_picks` of its scores where the hold is measured; ``world_model``
    adds its imagination of the final GelSight frame from each candidate's executed actions to
    :func:`end_hold_touch` (source ``executed``)."""
    outcomes_file = directory / "episodes.jsonl"
    if not outcomes_file.is_file():
        raise FileNotFoundError(
            f"--candidates {directory}: no episodes.jsonl (not a record-candidates output)"
        )
    outcomes = {int(row["seed"]): row for row in read_jsonl(outcomes_file)}
    config_file = directory / "record_config.json"
    task = json.loads(config_file.read_text()).get("task", "wipe") if config_file.is_file() else "wipe"
    margin, done = stage_bounds(task, stage_margin)
    hold = (goal_hold_progress(task) or 0.0) + margin
    episodes, num_candidates = [], 0
    for path in candidate_files(directory):
        with np.load(path) as z:
            if "progress" not in z:
                raise KeyError(f"{path}: no 'progress' array")
            seed = int(z["seed"][0])
            num_candidates = int(z["progress"].shape[1])
            ends = z[END_STATE][..., :3] if END_STATE in z else None
            held = held_after = None
            if START_STATE in z and START_GEL in z:
                gel = z[START_GEL]
                held = held_steps(task, z[START_STATE][:, -1], gel)
                if held is not None and MID_STATE in z and MID_GEL in z:
                    held_after = held_steps(task, z[MID_STATE][..., -1], z[MID_GEL], gel[0])
            room = episode_room(z["progress"], hold, tolerance, ends, done, held, held_after)
            if held is not None and END_STATE in z and END_GEL in z:
                held_end = held_steps(task, z[END_STATE][..., -1], z[END_GEL], gel[0])
                touches = {
                    source: gel_touch(z[key.format(GEL_CAMERA)], gel[0])
                    for source, key in FINAL_FRAMES.items()
                    if key.format(GEL_CAMERA) in z
                }
                if world_model is not None:
                    touches["executed"] = gel_touch(reimagined_gel(path, world_model), gel[0])
                if "actions" in z:  # the gripper opening most over the lookahead: what lets the object go
                    touches["grip_command"] = z["actions"][..., GRIP].min(axis=-1)
                room["end_hold_touch"] = end_hold_touch(held, held_end, touches)
            if verifier is not None and held_after is not None:
                room["verifier_hold_picks"] = verifier_hold_picks(held, held_after, verifier(path, z))
        if seed not in outcomes:
            raise KeyError(f"{path}: seed {seed} has no line in {outcomes_file}")
        outcome = {k: outcomes[seed][k] for k in (*PAIRED_KEYS, *LIQUID) if k in outcomes[seed]}
        episodes.append({"seed": seed, **outcome, **room})
    return task, num_candidates, episodes


def summarise(episodes: list[dict]) -> dict:
    """Totals over episodes of :func:`episode_room` with their outcomes."""
    stage = sum(e["stage_steps"] for e in episodes)
    no_room = sum(e["no_room_steps"] for e in episodes)
    spreads = [s for e in episodes for s in e["spreads"]]
    ends = [d for e in episodes for d in e["end_distances"]]
    stalled = [
        e["final_no_room_run"]
        for e in episodes
        if e["visual_success"] and not e["is_success"] and e["stage_steps"] > 0
    ]
    return {
        "episodes": len(episodes),
        "completed": sum(bool(e["is_success"]) for e in episodes),
        "visual": sum(bool(e["visual_success"]) for e in episodes),
        "contact": sum(bool(e.get("contact_success", False)) for e in episodes),
        **(
            {"liquid_in_a_cup": sum(e["transferred"] > 0 for e in episodes)}
            if episodes and all("transferred" in e for e in episodes)
            else {}
        ),
        "stage_steps": stage,
        "no_room_steps": no_room,
        "no_room_share": no_room / stage if stage else float("nan"),
        "median_spread": float(np.median(spreads)) if spreads else float("nan"),
        "mean_end_distance_m": float(np.mean(ends)) if ends else float("nan"),
        "failed_on_goal_side": len(stalled),
        "final_no_room_runs": stalled,
        "median_final_no_room_run": float(np.median(stalled)) if stalled else float("nan"),
        **held_summary(episodes),
        "per_episode": [
            {
                k: v
                for k, v in e.items()
                if k not in ("spreads", "end_distances", "verifier_hold_picks", "end_hold_touch")
            }
            for e in episodes
        ],
    }


def held_summary(episodes: list[dict]) -> dict:
    """The stage steps that start with the object held, and the runs of held steps from the arrival (over
    the episodes that reach the stage), where every episode was measured; else nothing."""
    if not episodes or not all("held_stage_steps" in e for e in episodes):
        return {}
    stage = sum(e["stage_steps"] for e in episodes)
    held = sum(e["held_stage_steps"] for e in episodes)
    runs = [e["held_from_arrival"] for e in episodes if e["stage_steps"] > 0]
    summary = {
        "held_stage_steps": held,
        "held_stage_share": held / stage if stage else float("nan"),
        "held_from_arrival": runs,
        "median_held_from_arrival": float(np.median(runs)) if runs else float("nan"),
    }
    if all("kept_shares_at_losses" in e for e in episodes):
        shares = [x for e in episodes for x in e["kept_shares_at_losses"]]
        summary["hold_losses"] = len(shares)
        summary["hold_losses_some_candidate_kept"] = sum(x > 0 for x in shares)
        summary["mean_kept_share_at_losses"] = float(np.mean(shares)) if shares else float("nan")
    if all("end_hold_touch" in e for e in episodes):
        pooled = {
            k: [x for e in episodes for x in e["end_hold_touch"].get(k, [])] for k in ("held", *HOLD_SIGNALS)
        }
        summary["end_hold_touch"] = {
            "candidates": len(pooled["held"]),
            "held_share": float(np.mean(pooled["held"])) if pooled["held"] else float("nan"),
            **{
                f"{source}_auc": separation_auc(pooled[source], pooled["held"])
                for source in HOLD_SIGNALS
                if pooled[source] and len(pooled[source]) == len(pooled["held"])
            },
        }
    if all("verifier_hold_picks" in e for e in episodes):
        picks = [x for e in episodes for x in e["verifier_hold_picks"]]
        summary["verifier_hold"] = {
            "split_steps": len(picks),
            "keepers_share": float(np.mean([x["keepers_share"] for x in picks])) if picks else float("nan"),
            **{
                f"{source}_pick_keeps": float(np.mean([x[f"{source}_pick_keeps"] for x in picks]))
                if picks
                else float("nan")
                for source in FINAL_FRAMES
                if not picks or f"{source}_pick_keeps" in picks[0]
            },
        }
    return summary


def group_room(
    directories: list[Path],
    tolerance: float,
    stage_margin: float | None = None,
    verifier: SetScorer | None = None,
    world_model=None,
) -> dict:
    """One table row: the episodes of several directories (e.g. two seed ranges recorded side by side)."""
    tasks, sizes, episodes = set(), set(), []
    for directory in directories:
        task, n, eps = directory_episodes(directory, tolerance, stage_margin, verifier, world_model)
        tasks.add(task)
        sizes.add(n)
        episodes += eps
    if len(tasks) > 1 or len(sizes) > 1:
        raise ValueError(f"--candidates {[str(d) for d in directories]}: mixes tasks {tasks} or N {sizes}")
    episodes.sort(key=lambda e: e["seed"])
    task = tasks.pop()
    return {
        "directories": [str(d) for d in directories],
        "task": task,
        "stage_margin": stage_bounds(task, stage_margin)[0],
        "num_candidates": sizes.pop(),
        **summarise(episodes),
    }


def by_seed(row: dict) -> dict[tuple, dict]:
    """A row's episodes keyed as :func:`~lerobot_vital.experiment.report.paired_differences` pairs them."""
    return {(e["seed"],): e for e in row["per_episode"]}


def load_verifier_score(spec: str) -> SetScorer:
    """The :data:`SetScorer` of a ``path[@camera]`` visual verifier on frames; the camera defaults to the one
    it was trained on."""
    import torch

    from lerobot_vital.verifiers import load_visual_verifier_on_camera

    verifier, camera = load_visual_verifier_on_camera(spec)

    def score(frames: np.ndarray, text: str) -> np.ndarray:
        with torch.inference_mode():
            x = torch.from_numpy(np.asarray(frames)).float() / 255.0
            return verifier.score(x, text).float().cpu().numpy()

    return frame_scorer(score, camera)


def load_latent_scorer(verifier_path: str, policy_path: str, cache: str | None, seed: int) -> SetScorer:
    """The :data:`SetScorer` of a latent progress head (``lerobot-vital-train-latent-verifier``) for the
    steered policy ``policy_path``: every candidate imagined again as that policy imagines it (the draw of
    ``seed``; kept in ``cache``, so a trainer's ``imagined/`` directory with its seed, 1 for its held-out
    sets, is read rather than imagined again), its final latents scored: source ``imagined`` only."""
    import tempfile

    from lerobot_vital.experiment.diagnostics import load_steered
    from lerobot_vital.scripts.train_latent_verifier import imagined_latents
    from lerobot_vital.verifiers.training import score_latent_sets

    # the policy steering with the head checks that it reads this world model's latents
    policy, _, _ = load_steered(
        policy_path, "visual_lookahead", lookahead_draws=1, visual_verifier_path=verifier_path
    )
    head = policy.visual_verifier
    if not hasattr(head, "score_latents"):
        raise ValueError(f"--latent_verifier {verifier_path}: not a latent progress verifier")
    keys = [*head.latent_keys, *([head.config.state_key] if head.config.state_key else [])]
    store = Path(cache) if cache else Path(tempfile.mkdtemp(prefix="imagined_"))

    def scores(path: Path, z) -> dict[str, np.ndarray]:
        (draw,), _, texts = imagined_latents([path], policy, policy_path, store, 1, seed, keys)
        return {"imagined": score_latent_sets(head, draw, texts)}

    return scores


def print_source_table(
    results: dict,
    key: str,
    title: str,
    columns: list[str],
    counts: tuple[str, str],
    values: list[str],
    fmt: Callable[[float], str],
) -> None:
    """A table of the rows that report ``key``: their count and share (``counts``), then each of ``values``
    formatted by ``fmt`` ("-" where a row does not report it)."""
    seen = [(name, r[key]) for name, r in results.items() if key in r]
    if not seen:
        return
    count, share = counts
    print(f"\n{title}")
    print_markdown_table(
        ["candidate sets", *columns],
        [
            [name, str(v[count]), f"{100 * v[share]:.0f} %", *(fmt(v[k]) if k in v else "-" for k in values)]
            for name, v in seen
        ],
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--candidates",
        nargs="+",
        required=True,
        help="record-candidates output directories; one row each, or comma-separated directories per row",
    )
    parser.add_argument("--names", nargs="*", help="a row name per directory (default: the directory names)")
    parser.add_argument("--tolerance", type=float, default=0.005, help="progress spread counted as no room")
    parser.add_argument(
        "--stage_margin",
        type=float,
        default=None,
        help="progress above the hold progress the stage starts at (default: 0.01 on wiping, 0 on the pipette)",
    )
    parser.add_argument(
        "--paired_against",
        default=None,
        help="a row name: every other row's outcomes paired episode by episode (by seed) against it",
    )
    parser.add_argument(
        "--verifier",
        default=None,
        help="a visual verifier directory (path[@camera]): does its best-scored candidate keep the hold?",
    )
    parser.add_argument(
        "--latent_verifier",
        default=None,
        help="a latent progress head directory, with --policy_path: does its best-scored candidate keep the hold?",
    )
    parser.add_argument("--policy_path", default=None, help="the steered policy the latent head is for")
    parser.add_argument(
        "--imagined_cache",
        default=None,
        help="where the latent head's imagined latents are kept (its trainer's imagined/ directory)",
    )
    parser.add_argument("--latent_seed", type=int, default=1, help="the imagination's draw seed")
    parser.add_argument(
        "--world_model",
        default=None,
        help="a world model (pretrained_model directory): does its imagination from the executed actions show the drop?",
    )
    parser.add_argument("--out", default=None, help="JSON output")
    args = parser.parse_args()
    world_model = None
    if args.world_model is not None:
        from lerobot_vital.world_model.model import load_world_model

        world_model = load_world_model(args.world_model)
    if args.verifier is not None and args.latent_verifier is not None:
        raise ValueError("--verifier and --latent_verifier: give one of them")
    verifier = None
    if args.verifier is not None:
        verifier = load_verifier_score(args.verifier)
    if args.latent_verifier is not None:
        if args.policy_path is None:
            raise ValueError("--latent_verifier: give the steered policy it is for (--policy_path=...)")
        verifier = load_latent_scorer(
            args.latent_verifier, args.policy_path, args.imagined_cache, args.latent_seed
        )
    names = args.names or [Path(d.split(",")[0]).name for d in args.candidates]
    if len(names) != len(args.candidates):
        raise ValueError(f"--names: {len(names)} names for {len(args.candidates)} --candidates directories")
    rows, results = [], {}
    for name, group in zip(names, args.candidates, strict=True):
        r = group_room(
            [Path(d) for d in group.split(",") if d], args.tolerance, args.stage_margin, verifier, world_model
        )
        results[name] = r
        rows.append(
            [
                name,
                str(r["num_candidates"]),
                f"{r['completed']} of {r['episodes']}",
                str(r["visual"]),
                str(r["contact"]),
                str(r["stage_steps"]),
                f"{r['no_room_steps']} ({100 * r['no_room_share']:.0f} %)",
                f"{r['median_spread']:.3f}",
                f"{100 * r['mean_end_distance_m']:.2f}",
                f"{r['failed_on_goal_side']}: {r['median_final_no_room_run']:g} ({r['final_no_room_runs']})",
                (
                    f"{r['held_stage_steps']} ({100 * r['held_stage_share']:.0f} %); "
                    f"{r['median_held_from_arrival']:g} ({r['held_from_arrival']})"
                    + (
                        f"; {r['hold_losses']} losses, {r['hold_losses_some_candidate_kept']} with a candidate "
                        f"keeping it ({100 * r['mean_kept_share_at_losses']:.0f} % of them, mean)"
                        if "hold_losses" in r
                        else ""
                    )
                    if "held_stage_steps" in r
                    else "-"
                ),
            ]
        )
    paired_key = f"paired_against_{args.paired_against}"
    if args.paired_against is not None:
        if args.paired_against not in results:
            raise ValueError(f"--paired_against {args.paired_against!r}: not one of --names {names}")
        reference = by_seed(results[args.paired_against])
        for name, r in results.items():
            if name != args.paired_against:
                r[paired_key] = paired_differences(reference, by_seed(r))
    print_markdown_table(
        [
            "candidate sets",
            "N",
            "completed",
            "visual",
            "contact",
            "task-stage steps",
            "no candidate above the least",
            "median spread",
            "candidates' final tool positions apart (cm, mean)",
            "failed on the commanded side: final no-room run, median (each)",
            "stage steps holding the object; held from the arrival, median (each); hold losses",
        ],
        rows,
    )
    which = args.verifier or args.latent_verifier
    print_source_table(
        results,
        "verifier_hold",
        f"does {which}'s best candidate keep the hold (steps whose candidates split on it)?",
        ["split steps", "keepers' share (a random pick)", "real frames", "imagined frames"],
        ("split_steps", "keepers_share"),
        [f"{source}_pick_keeps" for source in FINAL_FRAMES],
        lambda x: f"{100 * x:.0f} %",
    )
    print_source_table(
        results,
        "end_hold_touch",
        "what tells the candidates that still hold the object at the end of the lookahead (AUC)?",
        [
            "candidates at split steps",
            "still held",
            "real final GelSight touch",
            "imagined (recorded)",
            f"imagined from the executed actions ({args.world_model})",
            "lowest gripper command",
        ],
        ("candidates", "held_share"),
        [f"{source}_auc" for source in HOLD_SIGNALS],
        lambda x: f"{x:.3f}",
    )
    paired = [(name, r[paired_key]) for name, r in results.items() if paired_key in r]
    if paired:
        keys = [k for k in PAIRED_KEYS if k in paired[0][1]]
        print(f"\npaired against {args.paired_against} (percentage points, by seed):")
        print_markdown_table(
            ["candidate sets", "n", *keys],
            [
                [name, str(d["n"]), *(f"{d[k]['diff']:+.1f} ± {d[k]['diff_se']:.1f}" for k in keys)]
                for name, d in paired
            ],
        )
    if args.out:
        write_json(
            args.out,
            {
                "tolerance": args.tolerance,
                "stage_margin": args.stage_margin,
                **({"verifier": args.verifier} if args.verifier else {}),
                **({"world_model": args.world_model} if args.world_model else {}),
                **(
                    {"latent_verifier": args.latent_verifier, "policy_path": args.policy_path}
                    if args.latent_verifier
                    else {}
                ),
                "results": results,
            },
        )


if __name__ == "__main__":
    main()
