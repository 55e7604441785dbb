"""``lerobot-vital-eval-verifiers``: preference-order accuracy of the verifiers on GT and Pred (App. F).

    lerobot-vital-eval-verifiers --visual outputs/verifiers/visual --tactile outputs/verifiers/tactile \\
        --world_model outputs/world_model/pretrained_model --dataset_root data/vital_sim \\
        --output_dir outputs/verifiers/eval

Writes ``preference_accuracy.json``, ``table.md`` (like the paper's Table 2, accuracy ± binomial SE with the
number of pairs) and ``reward_trace_<task>.png`` (visual and tactile reward over one episode per task, GT
solid and Pred dashed, phase switches marked; like Fig. 5), and prints the table.
"""

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import torch
from tqdm import tqdm

from lerobot_vital.scripts._cli import run_cli
from lerobot_vital.scripts.train_verifiers import held_out_episodes, load_world_model_or_none
from lerobot_vital.steering.interfaces import LatentWorldModel, image_keys_of
from lerobot_vital.verifiers import load_tactile_verifier, load_visual_verifier
from lerobot_vital.verifiers.data import encode_episode, load_episodes, read_episode_labels
from lerobot_vital.verifiers.evaluation import (
    evaluate_preferences,
    format_table,
    plot_reward_traces,
    retarget_visual,
    score_episode,
)
from lerobot_vital.verifiers.task_texts import DEFAULT_PHASE_PLANS, plan_for, rival_instructions, task_family

logger = logging.getLogger(__name__)


@dataclass
class EvalVerifiersConfig:
    """Rank held-out rollouts by mean verifier reward and compare with their outcome labels."""

    #: visual verifier: saved directory / Hub id, or a spec (``clip``, ``robometer``); "" = skip.
    visual: str = "outputs/verifiers/visual"
    #: tactile verifier: saved directory / Hub id, or ``anytouch2_clip``; "" = skip.
    tactile: str = "outputs/verifiers/tactile"
    #: saved world model (tactile latents, and the Pred source); "" = GT visual only.
    world_model: str = "outputs/world_model/pretrained_model"
    dataset_root: str = "data/vital_sim"
    repo_id: str = "local/vital_sim"
    output_dir: str = "outputs/verifiers/eval"
    image_key: str = "observation.images.front"
    #: episodes to evaluate; empty = the held-out episodes recorded by training (train_info.json beside the
    #: visual or tactile verifier, else beside the world model), else ``num_val_episodes`` chosen with ``seed``.
    episodes: list[int] = field(default_factory=list)
    num_val_episodes: int = 30
    seed: int = 42
    #: which sources to score: gt, pred.
    sources: list[str] = field(default_factory=lambda: ["gt", "pred"])
    #: episode labels compared with the visual / tactile rankings (meta/vital_episode_labels.jsonl keys).
    visual_label: str = "visual_success"
    tactile_label: str = "contact_success"
    #: also score every episode under each rival goal's instruction, as a visual failure (an episode that
    #: wiped the black marks fails "wipe the orange marks"), so the visual verifier has pairs that differ in
    #: outcome even when every held-out episode reaches its own goal (demonstrations).
    rival_goals: bool = True
    #: at most this many pairs per task and modality, drawn with ``seed`` (0 = all pairs).
    max_pairs: int = 0
    #: phase-plan YAML files (``plans:`` lists); empty = the paper's plans built in.
    phase_plans: list[str] = field(default_factory=list)
    batch_size: int = 64
    device: str = "cpu"
    #: CPU threads for torch (0 = torch's default; on a shared CPU one thread avoids oversubscription).
    torch_threads: int = 1
    #: instead of scoring, merge the preference_accuracy.json of earlier runs (one per task, each with its
    #: own dataset, world model and verifiers) into one table in output_dir.
    merge: list[str] = field(default_factory=list)


def _episodes_to_eval(cfg: EvalVerifiersConfig, all_eps: list[int]) -> list[int]:
    if cfg.episodes:
        return list(cfg.episodes)
    for path in (cfg.visual, cfg.tactile):
        info = Path(path).parent / "train_info.json" if path else None
        if info is not None and info.is_file():
            val = json.loads(info.read_text()).get("val_episodes")
            if val:
                return sorted(int(v) for v in val)
    return held_out_episodes(cfg.world_model, all_eps, cfg.num_val_episodes, cfg.seed, cfg.dataset_root)


def rival_episodes(episodes: list, label_key: str, plans: dict | None = None) -> list:
    """Each episode that reached its own goal again under every rival goal's instruction, as a visual failure.

    The goals of a task exclude each other, so an episode that reached its goal did not reach a rival one
    (one that failed its own goal may have reached a rival, so it is not used). The copies share the frames
    (nothing is copied) and get negative indices, ``-1 - position``.
    """
    from dataclasses import replace

    out = []
    for ep in episodes:
        if not ep.labels.get(label_key):
            continue
        for rival in rival_instructions(ep.task, plans):
            labels = {**ep.labels, label_key: False, "rival_of": ep.index, "task": rival}
            out.append(replace(ep, index=-1 - len(out), task=rival, labels=labels))
    return out


def _load_plans(files: list[str]) -> dict:
    if not files:
        return DEFAULT_PHASE_PLANS
    import yaml

    plans = {}
    for f in files:
        if not Path(f).is_file():
            raise FileNotFoundError(f"phase_plans file not found: {f}")
        data = yaml.safe_load(Path(f).read_text())
        for p in data.get("plans", [data]):
            if "instruction" not in p or "phases" not in p:
                raise KeyError(f"{f}: every plan needs 'instruction' and 'phases'")
            plans[p["instruction"]] = p
    return plans


def run(cfg: EvalVerifiersConfig, world_model: LatentWorldModel | None = None) -> dict:
    """Run with ``cfg``; ``world_model`` (any LatentWorldModel) replaces loading ``cfg.world_model``."""
    if cfg.merge:
        return merge_results(cfg.merge, Path(cfg.output_dir))
    bad = set(cfg.sources) - {"gt", "pred"}
    if bad:
        raise ValueError(f"sources: unknown {sorted(bad)}; use gt and/or pred")
    torch.manual_seed(cfg.seed)
    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    out = Path(cfg.output_dir)
    if world_model is None:
        world_model = load_world_model_or_none(cfg.world_model, cfg.device)
    if world_model is None and ("pred" in cfg.sources or cfg.tactile):
        raise ValueError("--world_model is needed for the Pred source and for tactile latents")
    visual = load_visual_verifier(cfg.visual, device=cfg.device) if cfg.visual else None
    tactile = load_tactile_verifier(cfg.tactile, device=cfg.device) if cfg.tactile else None
    plans = _load_plans(cfg.phase_plans)

    labels = read_episode_labels(cfg.dataset_root)
    if not labels:
        raise FileNotFoundError(f"{cfg.dataset_root}/meta/vital_episode_labels.jsonl is missing or empty")
    episode_ids = _episodes_to_eval(cfg, sorted(labels))
    keys = [cfg.image_key]
    if world_model is not None:
        keys = list(dict.fromkeys([cfg.image_key, *image_keys_of(world_model)]))
    episodes = load_episodes(cfg.dataset_root, cfg.repo_id, episodes=episode_ids, image_keys=keys)

    traces: dict[str, list] = {s: [] for s in cfg.sources}
    needs_latents = world_model is not None and (
        "pred" in cfg.sources or ("gt" in cfg.sources and tactile is not None)
    )
    for ep in tqdm(episodes, desc="scoring episodes"):
        # both sources start from the same encoding of the episode
        encoded = encode_episode(world_model, ep, cfg.batch_size) if needs_latents else None
        for source in cfg.sources:
            traces[source].append(
                score_episode(
                    ep, visual, tactile, world_model, source, cfg.image_key, plans, cfg.batch_size, encoded
                )
            )

    label_keys = {}
    if visual is not None:
        label_keys["visual"] = cfg.visual_label
    if tactile is not None:
        label_keys["tactile"] = cfg.tactile_label
    results = evaluate_preferences(traces, episodes, label_keys, cfg.max_pairs, cfg.seed)
    if cfg.rival_goals and visual is not None:
        rivals = rival_episodes(episodes, cfg.visual_label, plans)
        position = {ep.index: i for i, ep in enumerate(episodes)}
        for ep in tqdm(rivals, desc="scoring under rival goals"):
            for source in cfg.sources:
                # the rival goals' texts were scored with the episode (no second world-model pass)
                own = traces[source][position[ep.labels["rival_of"]]]
                trace = retarget_visual(own, ep.task, plan_for(ep.task, plans))
                if trace is None:
                    trace = score_episode(
                        ep, visual, None, world_model, source, cfg.image_key, plans, cfg.batch_size
                    )
                trace.episode = ep.index
                traces[source].append(trace)
        visual_results = evaluate_preferences(
            traces,
            episodes + rivals,
            {"visual": cfg.visual_label},
            cfg.max_pairs,
            cfg.seed,
        )
        for family, res in visual_results.items():
            results.setdefault(family, {})["visual"] = res["visual"]
    names = {}
    if visual is not None:
        names["visual"] = (
            f"Visual ({Path(cfg.visual).name if Path(cfg.visual).exists() else cfg.visual}, {type(visual).__name__})"
        )
    if tactile is not None:
        names["tactile"] = f"Tactile ({type(tactile).__name__})"
    table = format_table(results, names)
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(table)
    payload = {"config": draccus.encode(cfg), "episodes": episode_ids, "names": names, "results": results}
    (out / "preference_accuracy.json").write_text(json.dumps(_finite(payload), indent=2))

    for family in sorted({task_family(ep.task) for ep in episodes}):
        idx = next(i for i, ep in enumerate(episodes) if task_family(ep.task) == family)
        ep = episodes[idx]
        plot_reward_traces(
            [traces[s][idx] for s in cfg.sources],
            plan_for(ep.task, plans),
            out / f"reward_trace_{family}.png",
            title=f"{ep.task} (episode {ep.index}, labels {ep.labels.get(cfg.visual_label)}/{ep.labels.get(cfg.tactile_label)})",
        )
    logger.info("wrote %s", out)
    return payload


def _finite(obj):
    """NaN -> None, so the JSON is strict."""
    if isinstance(obj, float):
        return None if math.isnan(obj) else obj
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def merge_results(files: list[str], out: Path) -> dict:
    """One table from several runs' ``preference_accuracy.json`` (tasks must not repeat)."""
    merged: dict = {}
    names: dict = {}
    for f in files:
        path = Path(f)
        if not path.is_file():
            raise FileNotFoundError(f"merge: {path} not found")
        payload = json.loads(path.read_text())
        for family, res in payload["results"].items():
            if family == "average":
                continue
            if family in merged:
                raise ValueError(f"merge: task {family!r} appears in more than one file ({path})")
            merged[family] = res
        names.update(payload.get("names", {}))
    average: dict = {}
    for modality in ("visual", "tactile"):
        for source in ("gt", "pred"):
            accs = [r[modality][source]["accuracy"] for r in merged.values() if source in r.get(modality, {})]
            accs = [a for a in accs if a is not None and not math.isnan(a)]
            if accs:
                average.setdefault(modality, {})[source] = {"accuracy": sum(accs) / len(accs)}
    merged["average"] = average
    table = format_table(merged, names or {"visual": "Visual", "tactile": "Tactile"})
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(table)
    result = {"merged_from": files, "names": names, "results": merged}
    (out / "preference_accuracy.json").write_text(json.dumps(result, indent=2))
    return result


@draccus.wrap()
def evaluate(cfg: EvalVerifiersConfig) -> dict:
    return run(cfg)


def main() -> None:
    run_cli(evaluate, "lerobot-vital-eval-verifiers")


if __name__ == "__main__":
    main()
