"""Reports of the simulated experiment: success (Fig. 3), runtime (Table 3), verifiers (Table 2), WM (App. D).

Reads only what the pipeline wrote (per-episode logs of the env, steering traces, eval JSONs) and writes
``experiment.json``, ``experiment.md`` and ``success.png`` into the results directory.
"""

from __future__ import annotations

import json
import math
import shutil
import statistics
from pathlib import Path

from lerobot_vital.envs.configuration_vital_sim import ACTION_NAMES
from lerobot_vital.experiment.pipeline import GOALS, METHODS, ExperimentConfig, TaskRun, maybe_json
from lerobot_vital.steering.timing import STAGES, machine_description


def binomial_se(successes: int, n: int) -> float:
    """Standard error of a success rate, in percentage points."""
    if n == 0:
        return float("nan")
    p = successes / n
    return 100.0 * math.sqrt(p * (1 - p) / n)


def read_jsonl(path: Path) -> list[dict]:
    return (
        [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []
    )


#: per-episode outcomes compared episode by episode (:func:`paired_differences`), in percent
PAIRED_KEYS = ("is_success", "visual_success", "contact_success", "progress", "erased")


def eval_episodes(eval_dir: str | Path, method: str) -> dict[tuple[str, int], dict]:
    """The episodes of ``method`` in one evaluation folder (``<root>/<task>/<eval_name>``: one
    ``<method>/<goal>.episodes.jsonl`` per goal), keyed by (goal, seed)."""
    files = sorted((Path(eval_dir) / method).glob("*.episodes.jsonl"))
    if not files:
        raise FileNotFoundError(
            f"{Path(eval_dir) / method}: no <goal>.episodes.jsonl (not an evaluation of {method!r})"
        )
    episodes = {}
    for file in files:
        for e in read_jsonl(file):
            key = (str(e.get("goal", file.name.split(".", 1)[0])), int(e["seed"]))
            if key in episodes:
                raise ValueError(
                    f"{file}: goal {key[0]!r} seed {key[1]} appears twice in {Path(eval_dir) / method}"
                )
            episodes[key] = e
    return episodes


def paired_differences(base: dict[tuple, dict], new: dict[tuple, dict], keys=PAIRED_KEYS) -> dict:
    """Mean of each outcome in ``base`` and ``new`` (episodes keyed alike, e.g. by :func:`eval_episodes`)
    and the mean paired difference ``new - base`` with its standard error, in percent; only keys that
    every episode has. Both must hold the same episodes (the same goals and seeds)."""
    if sorted(base) != sorted(new):
        only = sorted(set(base) ^ set(new))
        raise ValueError(f"the two evaluations hold different episodes (goal, seed), e.g. {only[:4]}")
    if len(base) < 2:
        raise ValueError(f"paired differences need at least 2 episodes, got {len(base)}")
    pairs = sorted(base)
    out: dict = {"n": len(pairs)}
    for key in keys:
        if not all(key in base[p] and key in new[p] for p in pairs):
            continue
        a = [100.0 * float(base[p][key]) for p in pairs]
        b = [100.0 * float(new[p][key]) for p in pairs]
        d = [y - x for x, y in zip(a, b, strict=True)]
        out[key] = {
            "base": statistics.fmean(a),
            "new": statistics.fmean(b),
            "diff": statistics.fmean(d),
            "diff_se": statistics.stdev(d) / math.sqrt(len(d)),
        }
    return out


def method_success(tr: TaskRun, method: str) -> dict | None:
    """Overall / visual / contact success over both goals of a task, or None if not evaluated."""
    if not evaluated(tr, method):
        return None
    episodes = []
    for goal in GOALS[tr.task]:
        episodes += read_jsonl(Path(f"{tr.eval_dir(method, goal)}.episodes.jsonl"))
    if not episodes:
        return None
    n = len(episodes)
    row = {"n": n}
    for key, name in (
        ("is_success", "overall"),
        ("visual_success", "visual"),
        ("contact_success", "contact"),
    ):
        k = sum(bool(e[key]) for e in episodes)
        row[name] = 100.0 * k / n
        row[f"{name}_se"] = binomial_se(k, n)
    progress = [float(e["progress"]) for e in episodes if "progress" in e]
    if progress:  # the task's staged progress at the end, as the progress verifier is trained on it
        row["progress"] = 100.0 * sum(progress) / len(progress)
    if all("erased" in e for e in episodes):  # wiping: share of the goal's marks erased (of the 95 %)
        row["erased"] = 100.0 * sum(float(e["erased"]) for e in episodes) / n
    if all("grasped_steps" in e for e in episodes):  # episode logs written since grasps are counted
        k = sum(e["grasped_steps"] > 0 for e in episodes)
        row["grasped"], row["grasped_se"] = 100.0 * k / n, binomial_se(k, n)
        if all("steps" in e for e in episodes):  # held for at least half of the episode's steps
            k = sum(2 * e["grasped_steps"] >= e["steps"] for e in episodes)
            row["held"], row["held_se"] = 100.0 * k / n, binomial_se(k, n)
    for key in ("progress", "erased"):
        if (by_step := mean_by_step(episodes, key)) is not None:
            row[f"{key}_by_step"] = by_step
    return row


def mean_by_step(episodes: list[dict], key: str) -> dict[str, float] | None:
    """Mean ``key`` (%) by step, from the episode logs' ``<key>_trace`` (one sample every ``trace_every``
    steps and one at the last): an episode that ended early keeps its last value. None without traces."""
    traces = [e.get(f"{key}_trace") for e in episodes]
    if not traces or any(not t for t in traces):
        return None
    every, longest = episodes[0]["trace_every"], max(len(t) for t in traces)
    padded = [t + [t[-1]] * (longest - len(t)) for t in traces]
    return {str(every * (i + 1)): 100.0 * sum(t[i] for t in padded) / len(padded) for i in range(longest)}


def evaluated(tr: TaskRun, method: str) -> bool:
    """Whether every goal of ``method`` finished its lerobot-eval run (an interrupted one is left out)."""
    return all((tr.eval_dir(method, goal) / "eval_info.json").is_file() for goal in GOALS[tr.task])


def method_traces(tr: TaskRun, method: str) -> list[dict] | None:
    """Every steering-trace record of a method over both goals, or None if not evaluated."""
    if not evaluated(tr, method):
        return None
    return [
        r for goal in GOALS[tr.task] for r in read_jsonl(Path(f"{tr.eval_dir(method, goal)}.trace.jsonl"))
    ]


def method_runtime(tr: TaskRun, method: str) -> dict | None:
    """Median milliseconds per stage over all steering steps of a method, or None if not evaluated."""
    records = method_traces(tr, method)
    if not records:
        return None
    return {k: statistics.median(r["timing_ms"].get(k, 0.0) for r in records) for k in STAGES} | {
        "steps": len(records)
    }


def method_edit_shift(tr: TaskRun, method: str) -> dict | None:
    """ViTaL's editing strength: the mean over edited steering steps of ``edit_shift`` (per action dimension,
    mean |edited - anchor| of the executed actions, normalised units) and how many steps were edited; None
    when the method was not evaluated or never edited."""
    shifts = [
        r["edit_shift"]
        for r in method_traces(tr, method) or []
        if r.get("edit_shift") is not None and any(r["edit_shift"])
    ]
    if not shifts:
        return None
    names = ACTION_NAMES if len(shifts[0]) == len(ACTION_NAMES) else [f"a{i}" for i in range(len(shifts[0]))]
    return {n: statistics.fmean(s[i] for s in shifts) for i, n in enumerate(names)} | {"steps": len(shifts)}


def collect(cfg: ExperimentConfig) -> dict:
    out: dict = {"tasks": {}}
    for task in cfg.tasks:
        tr = TaskRun(cfg, task)
        out["tasks"][task] = {
            "success": {m: r for m in METHODS if (r := method_success(tr, m)) is not None},
            "runtime_ms": {m: r for m in METHODS if (r := method_runtime(tr, m)) is not None},
            "edit_shift": {m: r for m in METHODS if (r := method_edit_shift(tr, m)) is not None},
            "verifiers": maybe_json(tr.verifiers / "eval" / "preference_accuracy.json"),
            "world_model": {
                p.parent.name: json.loads(p.read_text())
                for p in sorted((tr.world_models / "eval").glob("*/metrics.json"))
            },
        }
    return out


def copy_videos(cfg: ExperimentConfig, results: Path, per_goal: int = 1) -> dict[str, list[str]]:
    """Copy the first ``per_goal`` lerobot-eval videos of every task, method and goal into
    ``results/videos`` (``<task>_<method>_<goal>_<n>.mp4``); returns the paths by task, relative to results."""
    out: dict[str, list[str]] = {}
    for task in cfg.tasks:
        tr = TaskRun(cfg, task)
        for method in (m for m in METHODS if evaluated(tr, m)):
            for goal_dir in sorted(tr.method_dir(method).glob("*/")):
                videos = sorted(goal_dir.glob("videos/**/*.mp4"), key=lambda p: (len(p.name), p.name))
                for i, video in enumerate(videos[:per_goal]):
                    dest = results / "videos" / f"{task}_{method}_{goal_dir.name}_{i}.mp4"
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(video, dest)
                    out.setdefault(task, []).append(str(dest.relative_to(results)))
    return out


def _success_table(data: dict) -> list[str]:
    lines = [
        "| task | method | overall | visual | contact | grasped the object | held it >= half the episode "
        "| mean final progress | marks erased | n |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, d in data["tasks"].items():
        for m, r in d["success"].items():
            keys = ("overall", "visual", "contact", "grasped", "held")
            cells = [f"{r[k]:.0f} ± {r[k + '_se']:.0f}" if k in r else "n/a" for k in keys]
            cells += [f"{r[k]:.1f}" if k in r else "n/a" for k in ("progress", "erased")]
            lines.append(f"| {task} | {m} | " + " | ".join(cells) + f" | {r['n']} |")
    return lines


def _runtime_table(data: dict) -> list[str]:
    lines = ["| task | method | " + " | ".join(STAGES) + " |", "|---|---|" + "---|" * len(STAGES)]
    for task, d in data["tasks"].items():
        for m, r in d["runtime_ms"].items():
            lines.append(f"| {task} | {m} | " + " | ".join(f"{r[k]:.0f}" for k in STAGES) + " |")
    return lines


def _edit_shift_table(data: dict) -> list[str]:
    rows = [(task, m, r) for task, d in data["tasks"].items() for m, r in d.get("edit_shift", {}).items()]
    if not rows:
        return []
    names = [k for k in rows[0][2] if k != "steps"]
    lines = [
        "| task | method | " + " | ".join(names) + " | edited steps |",
        "|---|---|" + "---|" * (len(names) + 1),
    ]
    for task, m, r in rows:
        lines.append(
            f"| {task} | {m} | "
            + " | ".join(f"{r.get(k, float('nan')):.3f}" for k in names)
            + f" | {r['steps']} |"
        )
    return lines


def _verifier_table(data: dict) -> list[str]:
    """Preference-order accuracy (App. F, like the paper's Table 2) of every task's verifiers."""
    lines = [
        "| task | verifier | GT % (± s.e., pairs) | Pred % (± s.e., pairs) |",
        "|---|---|---|---|",
    ]
    for task, d in data["tasks"].items():
        for kind, by_source in ((d.get("verifiers") or {}).get("results", {}).get(task) or {}).items():
            cells = [
                f"{100 * r['accuracy']:.1f} ± {100 * r['se']:.1f} ({r['pairs']})" if r else "n/a"
                for r in (by_source.get(src) for src in ("gt", "pred"))
            ]
            lines.append(f"| {task} | {kind} | " + " | ".join(cells) + " |")
    return lines if len(lines) > 2 else []


#: world-model metrics shown in the report: (label, section, key)
WORLD_MODEL_ROWS = (
    ("latent MSE, 2 chunks", "latent_rollout", "latent_mse/2/observation.images.gelsight"),
    ("state MSE, 2 chunks", "latent_rollout", "state_mse/2"),
    ("tactile flow end-point error (px)", "model", "observation.images.gelsight/flow_epe"),
    ("tactile gradient cosine", "model", "observation.images.gelsight/grad_cos"),
    ("height-map MAE", "model", "observation.images.gelsight/height_mae"),
    ("front view PSNR (dB)", "model", "observation.images.front/psnr"),
    ("front view foreground MSE", "model", "observation.images.front/fg_mse"),
)


def _world_model_table(data: dict) -> list[str]:
    """Held-out metrics of every task's world models (joint and ablations; App. D)."""
    lines = ["| task | world model | " + " | ".join(r[0] for r in WORLD_MODEL_ROWS) + " |"]
    lines.append("|---|---|" + "---|" * len(WORLD_MODEL_ROWS))
    for task, d in data["tasks"].items():
        for name, metrics in (d.get("world_model") or {}).items():
            cells = []
            for _, section, key in WORLD_MODEL_ROWS:
                v = metrics.get(section, {}).get(key)
                cells.append("n/a" if v is None else f"{v:.3g}")
            lines.append(f"| {task} | {name} | " + " | ".join(cells) + " |")
    return lines if len(lines) > 2 else []


#: the success measures of the paper's Fig. 3, in its order
SUCCESS_KINDS = ("overall", "visual", "contact")


def plot_success(data: dict, path: Path) -> None:
    """Bar chart like the paper's Fig. 3: one panel per task, overall / visual / contact success per
    method with binomial standard errors; a method not evaluated on a task has no bars there."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    tasks = [t for t, d in data["tasks"].items() if d["success"]]
    if not tasks:
        return
    methods = [m for m in METHODS if any(m in data["tasks"][t]["success"] for t in tasks)]
    fig, axes = plt.subplots(1, len(tasks), figsize=(1.2 + 3.4 * len(tasks), 3.4), sharey=True, squeeze=False)
    width = 0.8 / len(methods)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, task in zip(axes[0], tasks, strict=True):
        success = data["tasks"][task]["success"]
        for i, m in enumerate(methods):
            if m not in success:
                continue
            x = [j + i * width for j in range(len(SUCCESS_KINDS))]
            vals = [success[m][k] for k in SUCCESS_KINDS]
            errs = [success[m][f"{k}_se"] for k in SUCCESS_KINDS]
            colour = colours[i % len(colours)]
            ax.bar(x, vals, width, yerr=errs, color=colour, capsize=2)
        ax.set_xticks([j + 0.4 - width / 2 for j in range(len(SUCCESS_KINDS))], SUCCESS_KINDS)
        ax.set_title(task)
        ax.set_ylim(0, 105)
    axes[0][0].set_ylabel("success (%)")
    patches = [Patch(color=colours[i % len(colours)], label=m) for i, m in enumerate(methods)]
    fig.legend(handles=patches, fontsize=7, ncols=min(4, len(methods)), loc="upper center")
    fig.tight_layout(rect=(0, 0, 1, 0.86))
    fig.savefig(path, dpi=150)
    plt.close(fig)


def write_report(cfg: ExperimentConfig, machine: str | None = None) -> dict:
    data = collect(cfg)
    data["machine"] = machine or machine_description(device=cfg.device)
    data["eval_checkpoint"] = cfg.eval_checkpoint or "last"
    results = Path(cfg.results_dir)
    results.mkdir(parents=True, exist_ok=True)
    data["videos"] = copy_videos(cfg, results)
    (results / "experiment.json").write_text(json.dumps(data, indent=2))
    md = [
        "# Simulated experiment",
        "",
        f"Machine: {data['machine']}",
        "",
    ]
    if cfg.eval_checkpoint:
        md += [f"Base policies trained here evaluated at step {cfg.eval_checkpoint} (`eval_checkpoint`).", ""]
    if any(d["success"] for d in data["tasks"].values()):
        md += ["## Success (%, ± binomial s.e.)", ""] + _success_table(data)
        md += ["", "## Runtime per steering step (median ms)", ""] + _runtime_table(data)
    if edits := _edit_shift_table(data):
        md += ["", "## Tactile edit: mean |edited - anchor| per executed action (normalised units)", ""]
        md += edits
    if verifiers := _verifier_table(data):
        md += ["", "## Verifier preference-order accuracy (held-out episodes)", ""] + verifiers
    if world_models := _world_model_table(data):
        md += ["", "## World models (held-out episodes)", ""] + world_models
    if data["videos"]:
        md += ["", "## lerobot-eval videos (first episode per goal)", ""]
        md += [f"- [{Path(v).stem}]({v})" for task in data["videos"].values() for v in task]
    (results / "experiment.md").write_text("\n".join(md) + "\n")
    plot_success(data, results / "success.png")
    print("\n".join(md))
    return data
