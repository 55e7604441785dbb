import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import FRONT, GEL, STATE, ToyWorldModel

from lerobot_vital.scripts import eval_verifiers, train_verifiers
from lerobot_vital.verifiers import (
    load_tactile_verifier,
    load_visual_verifier,
    load_visual_verifier_on_camera,
)
from lerobot_vital.verifiers.data import (
    encode_episode,
    load_episodes,
    predict_episode,
    read_episode_labels,
    split_episodes,
)
from lerobot_vital.verifiers.evaluation import (
    binomial_se,
    follow_phases,
    preference_accuracy,
    preference_pairs,
)
from lerobot_vital.verifiers.task_texts import DEFAULT_PHASE_PLANS, stage_progress
from lerobot_vital.verifiers.training import episode_progress_targets


def test_preference_accuracy_and_standard_error():
    labels = [1.0, 0.0, 1.0, 0.0]
    pairs = preference_pairs(labels)
    assert len(pairs) == 4 and all(labels[i] != labels[j] for i, j in pairs)
    assert preference_accuracy([0.9, 0.1, 0.8, 0.2], labels, pairs) == 1.0
    assert preference_accuracy([0.1, 0.9, 0.2, 0.8], labels, pairs) == 0.0
    assert preference_accuracy([0.5, 0.5, 0.9, 0.1], labels, pairs) == 0.75  # the tie (0, 1) is wrong
    assert math.isclose(binomial_se(0.8, 40), math.sqrt(0.8 * 0.2 / 40))
    assert len(preference_pairs(labels, max_pairs=2, seed=1)) == 2


def test_follow_phases_threshold_then_hold():
    plan = DEFAULT_PHASE_PLANS["transfer the liquid to the yellow cup and return"]
    visual = torch.tensor([0.1, 0.5, 0.8, 0.9] + [0.9] * 50)
    phase = follow_phases(plan, {"transfer the liquid to the yellow cup": visual}, len(visual))
    assert phase[:3].tolist() == [0, 0, 0]  # passes 0.7 at step 2, switches after it
    assert phase[3] == 1 and phase[3 + 39] == 1 and phase[3 + 40] == 2


def test_stage_progress_split():
    assert stage_progress(0.25, 2, 0) == 0.5 and stage_progress(0.25, 2, 1) == 0.0
    assert stage_progress(0.75, 2, 0) == 1.0 and stage_progress(0.75, 2, 1) == 0.5


def test_candidate_targets_are_the_progress_of_the_text_s_own_stage():
    """A text-conditioned head's target for a set is its text's stage progress: the pipette's transfer
    text reads the first half of the task's progress (the arrival over the cup, 0.375, is 0.75 of it, past
    the phase threshold), its return text the second; a single-stage text reads the progress as it is."""
    from lerobot_vital.verifiers.task_texts import stage_targets, text_stage

    transfer, back = "transfer the liquid to the blue cup", "put the dropper back to the red cup"
    assert text_stage(transfer) == (0, 2) and text_stage(back) == (1, 2)
    assert text_stage("wipe the orange marks") == (0, 1) and text_stage("an unknown objective") == (0, 1)
    progress = np.array([[0.375, 0.0, 0.6], [0.75, 0.5, 1.0], [0.3, 0.0, 1.0]])
    got = stage_targets(progress, [transfer, back, "wipe the orange marks"])
    np.testing.assert_allclose(got, [[0.75, 0.0, 1.0], [0.5, 0.0, 1.0], [0.3, 0.0, 1.0]], atol=1e-6)
    for i, text in enumerate([transfer, back]):
        stage, num = text_stage(text)
        np.testing.assert_allclose(got[i], [stage_progress(p, num, stage) for p in progress[i]], atol=1e-6)
    with pytest.raises(ValueError, match="texts: 2 for 3 rows"):
        stage_targets(progress, [transfer, back])


def test_dataset_loading_and_targets(toy_dataset_root):
    episodes = load_episodes(toy_dataset_root, show_progress=False)
    labels = read_episode_labels(toy_dataset_root)
    assert len(episodes) == 8 and set(labels) == set(range(8))
    ep = episodes[0]
    assert ep.frames[FRONT].shape == (12, 3, 16, 16) and ep.frames[FRONT].max() <= 1
    assert ep.contact_state.shape == (12,) and ep.progress.shape == (12,)
    targets = dict(episode_progress_targets(ep))
    assert set(targets) == {"wipe the orange marks", "wipe the black marks"}
    assert targets["wipe the black marks"].abs().sum() == 0  # went to the commanded goal: rival is negative
    wrong = next(e for e in episodes if not e.labels["visual_success"])
    rival = [t for t in episode_progress_targets(wrong) if t[0] != wrong.task][0][1]
    assert rival[-1] > 0.5  # the wrong-goal episode went to the rival's region
    times, latents, images = predict_episode(ToyWorldModel(), ep, [FRONT])
    assert times.tolist() == list(range(2, 12)) and images[FRONT].shape == (10, 3, 16, 16)
    assert latents[GEL].shape == (10, 16, 3)
    # a stride computes only every k-th prediction and encoding, the same ones as the full pass
    times3, latents3, _ = predict_episode(ToyWorldModel(), ep, stride=3)
    assert times3.tolist() == [2, 5, 8, 11] and torch.allclose(latents3[GEL], latents[GEL][::3])
    full = encode_episode(ToyWorldModel(), ep)
    assert torch.allclose(encode_episode(ToyWorldModel(), ep, stride=3)[GEL], full[GEL][::3])


def toy_train_config(dataset_root, text_encoder_dir, out, progress, tactile):
    """Verifier training on the toy dataset (the world model is passed to ``run``), 2 held-out episodes."""
    return train_verifiers.TrainVerifiersConfig(
        dataset_root=dataset_root,
        repo_id="local/toy_wipe",
        world_model="",
        output_dir=str(out),
        text_encoder_path=text_encoder_dir,
        num_val_episodes=2,
        seed=0,
        progress=progress,
        tactile=tactile,
    )


def test_train_and_eval_end_to_end(toy_dataset_root, tiny_text_encoder_dir, tmp_path):
    out = tmp_path / "verifiers"
    cfg = toy_train_config(
        toy_dataset_root,
        tiny_text_encoder_dir,
        out,
        train_verifiers.ProgressTrainArgs(
            image_size=16, channels=[8, 16], hidden_dim=32, steps=200, batch_size=32, learning_rate=3e-3
        ),
        train_verifiers.TactileTrainArgs(hidden_dim=16, steps=200, batch_size=32),
    )
    info = train_verifiers.run(cfg, world_model=ToyWorldModel())
    # The held-out split is stratified by outcome: at least one episode of every outcome group.
    labels = [json.loads(x) for x in (Path(toy_dataset_root) / "meta" / "vital_episode_labels.jsonl").open()]
    groups = {(r["visual_success"], r["contact_success"]) for r in labels}
    held_out = {
        (r["visual_success"], r["contact_success"])
        for r in labels
        if r["episode_index"] in info["val_episodes"]
    }
    assert len(info["val_episodes"]) >= 2 and held_out == groups
    assert set(info["tactile"]["contact_state_counts"]) >= {"no_contact", "light", "firm"}
    visual = load_visual_verifier(out / "visual")
    # path[@camera]: the camera it was trained on unless one is named
    assert load_visual_verifier_on_camera(str(out / "visual"))[1] == visual.config.image_key
    on_wrist, camera = load_visual_verifier_on_camera(f"{out / 'visual'}@observation.images.wrist")
    assert camera == "observation.images.wrist" and isinstance(on_wrist, type(visual))
    tactile = load_tactile_verifier(out / "tactile")
    assert tactile.config.latent_dim == 3

    eval_cfg = eval_verifiers.EvalVerifiersConfig(
        visual=str(out / "visual"),
        tactile=str(out / "tactile"),
        world_model="",
        dataset_root=toy_dataset_root,
        repo_id="local/toy_wipe",
        output_dir=str(tmp_path / "eval"),
        episodes=list(range(8)),
    )
    payload = eval_verifiers.run(eval_cfg, world_model=ToyWorldModel())
    wipe = payload["results"]["wipe"]
    for modality in ("visual", "tactile"):
        for source in ("gt", "pred"):
            r = wipe[modality][source]
            # visual: 4 successes x (4 failures + the 4 successes again under the rival goal's instruction)
            assert r["pairs"] == (32 if modality == "visual" else 16)
            assert r["accuracy"] >= 0.75, (modality, source, r["scores"], r["labels"])
    saved = json.loads((tmp_path / "eval" / "preference_accuracy.json").read_text())
    assert saved["episodes"] == list(range(8))
    table = (tmp_path / "eval" / "table.md").read_text()
    assert table.startswith("| Verifier | Wipe GT | Wipe Pred |")
    assert (tmp_path / "eval" / "reward_trace_wipe.png").stat().st_size > 1000
    assert visual.score(torch.rand(3, 3, 16, 16), "wipe the orange marks").shape == (3,)

    result_file = str(tmp_path / "eval" / "preference_accuracy.json")
    merged = eval_verifiers.run(
        eval_verifiers.EvalVerifiersConfig(merge=[result_file], output_dir=str(tmp_path / "m"))
    )
    assert merged["results"]["wipe"]["tactile"]["gt"]["accuracy"] == wipe["tactile"]["gt"]["accuracy"]
    assert (tmp_path / "m" / "table.md").read_text().startswith("| Verifier | Wipe GT |")
    with pytest.raises(ValueError, match="more than one"):
        eval_verifiers.run(
            eval_verifiers.EvalVerifiersConfig(
                merge=[result_file, result_file], output_dir=str(tmp_path / "m")
            )
        )


def test_eval_needs_world_model_for_tactile(toy_dataset_root, tmp_path):
    cfg = eval_verifiers.EvalVerifiersConfig(
        world_model="", dataset_root=toy_dataset_root, output_dir=str(tmp_path)
    )
    with pytest.raises(ValueError, match="world_model"):
        eval_verifiers.run(cfg)


def test_stratified_split_holds_out_every_outcome():
    strata = {i: ("wipe", i % 4 == 0) for i in range(20)}  # 5 failures, 15 successes
    train, val = split_episodes(list(range(20)), 0.2, seed=3, strata=strata)
    assert sorted(train + val) == list(range(20)) and not set(train) & set(val)
    assert {strata[i] for i in val} == {("wipe", True), ("wipe", False)}
    assert split_episodes(list(range(20)), 0.2, seed=3, strata=strata) == (train, val)  # deterministic
    assert len(split_episodes(list(range(20)), 0.25, seed=0)[1]) == 5


def test_rival_goal_copies_are_visual_failures_of_successful_episodes():
    from lerobot_vital.verifiers.data import Episode

    def ep(i, task, ok):
        return Episode(i, task, {}, torch.zeros(2, 8), torch.zeros(2, 7), labels={"visual_success": ok})

    eps = [ep(0, "wipe the orange marks", True), ep(1, "wipe the black marks", False), ep(2, "cook", True)]
    rivals = eval_verifiers.rival_episodes(eps, "visual_success")
    assert [(r.task, r.index, r.labels["rival_of"], r.labels["visual_success"]) for r in rivals] == [
        ("wipe the black marks", -1, 0, False)
    ]
    assert rivals[0].state is eps[0].state  # frames are shared, not copied


def test_multi_phase_instructions_have_their_rival_goal():
    from lerobot_vital.verifiers.data import Episode
    from lerobot_vital.verifiers.task_texts import rival_instructions

    yellow = "transfer the liquid to the yellow cup and return"
    blue = "transfer the liquid to the blue cup and return"
    assert rival_instructions(yellow) == [blue] and rival_instructions(blue) == [yellow]
    assert rival_instructions("wipe the orange marks") == ["wipe the black marks"]
    assert rival_instructions("cook") == []
    eps = [Episode(0, yellow, {}, torch.zeros(2, 8), torch.zeros(2, 7), labels={"visual_success": True})]
    assert [r.task for r in eval_verifiers.rival_episodes(eps, "visual_success")] == [blue]


def test_a_failed_episode_that_never_reached_a_goal_region_is_no_rival_progress(toy_dataset_root):
    episodes = load_episodes(toy_dataset_root, show_progress=False)
    wrong = next(e for e in episodes if not e.labels["visual_success"])
    dropped = dataclasses.replace(wrong, contact_state=torch.zeros_like(wrong.contact_state))  # never touched
    targets = dict(episode_progress_targets(dropped))
    assert set(targets) == {"wipe the orange marks", "wipe the black marks"}
    assert all(t.abs().sum() == 0 for t in targets.values())  # went to neither goal, erased nothing
    touched = dict(episode_progress_targets(wrong))
    # the one that reached the rival keeps its ramp
    assert max(float(t.max()) for t in touched.values()) > 0.5


class CountingWorldModel(ToyWorldModel):
    """Counts the frames it encodes."""

    def __init__(self) -> None:
        super().__init__()
        self.encoded_frames = 0

    def encode(self, observation):
        self.encoded_frames += len(observation[STATE])
        return super().encode(observation)


def test_predictions_from_the_episode_encoding_match_encoding_again(toy_dataset_root):
    wm = CountingWorldModel()
    ep = load_episodes(toy_dataset_root, "local/toy_wipe", image_keys=[FRONT, GEL], show_progress=False)[0]
    for stride in (1, 3):
        encoded = encode_episode(wm, ep, stride=stride)
        before = wm.encoded_frames
        times, latents, images = predict_episode(wm, ep, [FRONT], stride=stride, encoded=encoded)
        assert wm.encoded_frames == before  # nothing encoded again
        times2, latents2, images2 = predict_episode(wm, ep, [FRONT], stride=stride)
        assert torch.equal(times, times2) and torch.allclose(latents[GEL], latents2[GEL])
        assert torch.allclose(images[FRONT], images2[FRONT])
    with pytest.raises(ValueError, match="stride 3"):
        predict_episode(wm, ep, stride=3, encoded=encode_episode(wm, ep))


def test_shared_prediction_pass_gives_the_tactile_head_the_same_frames(toy_dataset_root):
    wm = CountingWorldModel()
    episodes = load_episodes(toy_dataset_root, "local/toy_wipe", image_keys=[FRONT, GEL])[:3]
    done = {}
    for ep in episodes:
        done[ep.index], images = train_verifiers.tactile_latents(wm, ep, 1, True, [FRONT])
        assert len(images[FRONT]) == len(done[ep.index].times) == len(ep) - wm.block_size
    assert wm.encoded_frames == sum(len(ep) for ep in episodes)  # each frame encoded once
    shared = train_verifiers.tactile_dataset(wm, episodes, True, 1, done)
    assert wm.encoded_frames == sum(len(ep) for ep in episodes)  # the shared pass is not redone
    alone = train_verifiers.tactile_dataset(wm, episodes, True, 1)
    assert torch.equal(shared[0], alone[0]) and torch.equal(shared[1], alone[1])
    assert len(shared[1]) > sum(len(ep) for ep in episodes)  # GT frames plus predicted ones


def test_an_interrupted_run_keeps_the_verifier_it_saved(toy_dataset_root, tiny_text_encoder_dir, tmp_path):
    out = tmp_path / "verifiers"
    cfg = toy_train_config(
        toy_dataset_root,
        tiny_text_encoder_dir,
        out,
        train_verifiers.ProgressTrainArgs(image_size=16, channels=[8], hidden_dim=16, steps=5),
        train_verifiers.TactileTrainArgs(hidden_dim=8, steps=5, batch_size=16),
    )
    first = train_verifiers.run(cfg, world_model=ToyWorldModel())
    visual_weights = (out / "visual" / "model.safetensors").read_bytes()
    # a run stopped after the visual verifier: the tactile head and its entry are gone
    (out / "tactile" / "config.json").unlink()
    saved = json.loads((out / "train_info.json").read_text())
    del saved["tactile"]
    (out / "train_info.json").write_text(json.dumps(saved))
    second = train_verifiers.run(cfg, world_model=ToyWorldModel())
    assert (out / "visual" / "model.safetensors").read_bytes() == visual_weights
    assert second["visual"] == first["visual"]
    assert (out / "tactile" / "config.json").is_file() and "tactile" in second
    # --resume=false trains both again even on the same split
    third = train_verifiers.run(
        dataclasses.replace(cfg, resume=False, progress=dataclasses.replace(cfg.progress, steps=7)),
        world_model=ToyWorldModel(),
    )
    assert third["val_episodes"] == first["val_episodes"]
    assert (out / "visual" / "model.safetensors").read_bytes() != visual_weights
