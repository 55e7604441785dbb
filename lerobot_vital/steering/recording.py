"""A rerun recording of steering: what the policy saw, what each candidate imagined, and what it chose.

One ``.rrd`` file per steered policy, written as it steers (``--policy.rerun_path``), opened with
``rerun <file>``. Per steering step and env ``b`` (entity paths under ``env<b>/``):

- ``observation/<key>``: the real camera and GelSight frames the step steered on;
- ``imagined/chosen/<key>``: the chosen candidate's imagined frames at the end of the lookahead, decoded
  by the world model; ``imagined/candidates/<i>``: every candidate's imagined verifier-camera frame;
- ``scores/visual``, ``scores/tactile``: one series per candidate; ``chosen``, ``reward/visual`` (the
  chosen candidate's), ``reward/observed_visual`` (the real frame's), ``reward/edit`` (the tactile reward
  at the edit's last guided DDIM step), ``edit_shift/<dim>``;
- ``plan/candidates``, ``plan/anchor``, ``plan/executed``: each candidate's executed chunk as a 3D path, the
  running sum of the first three action dimensions in raw units (the end-effector's path for delta-position
  actions, as in the paper's tasks), the chosen anchor and the chunk actually executed (after the edit);
- ``action``: the executed actions in raw units, one per env step (a series per dimension); ``phase``: the
  phase and its objectives.

``timing_ms/<stage>`` holds the step's timing breakdown. Timelines: ``frame`` counts env steps over the
whole run (monotonic across episodes), ``episode`` and ``episode_step`` locate a step within its episode.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lerobot_vital.verifiers.candidates import frames_uint8

from .codec import PolicyCodec
from .interfaces import STATE_KEY, LatentWorldModel, image_keys_of
from .steerer import SteeringResult

#: colours of the paths: candidates, the anchor they were chosen from, the executed (edited) chunk
CANDIDATE_RGB, ANCHOR_RGB, EXECUTED_RGB = (150, 150, 150), (40, 120, 255), (255, 80, 40)


def _image(frame: Tensor) -> np.ndarray:
    """(3, H, W) or (W, 3, H, W) window in [0, 1] -> (H, W, 3) uint8 (a window shows its last frame)."""
    frame = frame[-1] if frame.dim() == 4 else frame
    return frames_uint8(frame.detach().float()).transpose(1, 2, 0)


def _path(actions: Tensor) -> np.ndarray:
    """(M, h, A) raw actions -> (M, h + 1, 3) running sums of the first three dimensions, from 0."""
    xyz = actions[..., :3].detach().float().cpu()
    if xyz.shape[-1] < 3:
        xyz = torch.nn.functional.pad(xyz, (0, 3 - xyz.shape[-1]))
    return torch.cat([torch.zeros_like(xyz[:, :1]), xyz.cumsum(dim=1)], dim=1).numpy()


class SteeringRecording:
    """Writes every steering step of a policy to a rerun ``.rrd`` file (see the module docstring).

    ``executed`` maps sampled horizons (M, T, A) to their executed actions (M, h, A)
    (``DiffusionSampler.executed``).

    Refuses to overwrite an existing file: a recording of an earlier run is never lost.
    """

    def __init__(
        self,
        path: str | Path,
        codec: PolicyCodec,
        executed: Callable[[Tensor], Tensor],
        world_model: LatentWorldModel | None,
        verifier_camera: str,
        application_id: str = "lerobot_vital",
        jpeg_quality: int = 90,
    ) -> None:
        try:
            import rerun as rr
        except ImportError as err:  # pragma: no cover - rerun-sdk is a dependency
            raise ImportError("policy.rerun_path needs rerun-sdk: pip install 'lerobot[viz]'") from err
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"policy.rerun_path={str(self.path)!r} exists: choose a new file")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rr, self.codec, self.executed, self.world_model = rr, codec, executed, world_model
        self.verifier_camera, self.jpeg_quality = verifier_camera, jpeg_quality
        self.stream = rr.RecordingStream(application_id)
        self.stream.save(str(self.path))
        self.frame = 0  # env steps over the whole run
        self._laid_out = False

    def _send_layout(self, image_keys: list[str], num_candidates: int, steered: bool) -> None:
        """The viewer's layout for env 0: real and imagined frames on the left, the candidates' imagined
        views below them, scores, rewards, paths, actions and phases on the right."""
        import rerun.blueprint as rrb

        def short(key: str) -> str:
            return key.rsplit(".", 1)[-1]

        env = "env0"
        frames = [
            rrb.Horizontal(
                *(
                    rrb.Spatial2DView(origin=f"{env}/observation/{k}", name=f"real {short(k)}")
                    for k in image_keys
                )
            )
        ]
        if steered:
            frames.append(
                rrb.Horizontal(
                    *(
                        rrb.Spatial2DView(
                            origin=f"{env}/imagined/chosen/{k}", name=f"chosen: imagined {short(k)}"
                        )
                        for k in image_keys
                    )
                )
            )
            frames.append(
                rrb.Grid(
                    *(
                        rrb.Spatial2DView(origin=f"{env}/imagined/candidates/{i}", name=f"candidate {i}")
                        for i in range(num_candidates)
                    ),
                    name="candidates: imagined " + short(self.verifier_camera),
                )
            )
        plots = [
            rrb.TimeSeriesView(origin=f"{env}/scores", name="candidates' scores"),
            rrb.TimeSeriesView(contents=[f"{env}/reward/**", f"{env}/chosen"], name="rewards, chosen"),
            rrb.Spatial3DView(origin=f"{env}/plan", name="chunk paths"),
            rrb.TimeSeriesView(origin=f"{env}/action", name="executed actions"),
            rrb.TextLogView(origin=f"{env}/phase", name="phase"),
        ]
        self.stream.send_blueprint(
            rrb.Blueprint(rrb.Horizontal(rrb.Vertical(*frames), rrb.Vertical(*plots)), collapse_panels=True)
        )

    def close(self) -> None:
        """Finish the file (its footer; a process that exits without it finishes it too)."""
        self.stream.flush()
        self.stream.disconnect()

    def _log_image(self, entity: str, frame: Tensor) -> None:
        self.stream.log(entity, self.rr.Image(_image(frame)).compress(jpeg_quality=self.jpeg_quality))

    def _set_time(self, episode: int, episode_step: int, offset: int = 0) -> None:
        self.stream.set_time("frame", sequence=self.frame + offset)
        self.stream.set_time("episode", sequence=episode)
        self.stream.set_time("episode_step", sequence=episode_step + offset)

    @torch.no_grad()
    def log(
        self,
        result: SteeringResult,
        raw_observation: dict[str, Tensor] | None,
        records: list[dict],
        episode: int,
        episode_step: int,
        steps: int | None = None,
    ) -> None:
        """One steering step: ``records`` are its trace records, one per env (the policy's ``trace``);
        ``steps``: how many of the chunk's actions run before the next step (None: all of them)."""
        rr, log = self.rr, self.stream.log
        self._set_time(episode, episode_step)
        executed = self.codec.unnormalize_action(result.actions)[:, :steps]  # (B, steps, A)
        batch, h = executed.shape[:2]
        n = result.candidates.shape[0] // batch if result.candidates is not None else 1
        imagined = self._decode(result.imagined)
        image_keys = [k for k in raw_observation or {} if k != STATE_KEY]
        if not self._laid_out:
            self._send_layout(image_keys, n, steered=bool(imagined))
            self._laid_out = True
        for key, value in records[0]["timing_ms"].items():
            log(f"timing_ms/{key}", rr.Scalars(float(value)))
        for b, record in enumerate(records):
            env = f"env{b}"
            log(
                f"{env}/phase",
                rr.TextLog(
                    f"phase {record['phase']}: visual {record['visual_text']!r}, tactile "
                    f"{record['tactile_text']!r}" + (" (switches)" if record.get("phase_switch") else "")
                ),
            )
            for key in image_keys:
                self._log_image(f"{env}/observation/{key}", raw_observation[key][b])
            chosen = record["chosen"]
            log(f"{env}/chosen", rr.Scalars(float(chosen)))
            for name in ("visual_reward", "observed_visual_reward"):
                if record.get(name) is not None:
                    log(f"{env}/reward/{name.removesuffix('_reward')}", rr.Scalars(float(record[name])))
            if record.get("edit_rewards"):
                log(f"{env}/reward/edit", rr.Scalars(float(record["edit_rewards"][-1])))
            for name, entity in (("visual_scores", "visual"), ("tactile_rewards", "tactile")):
                if record.get(name) is not None:
                    log(f"{env}/scores/{entity}", rr.Scalars(np.asarray(record[name], dtype=float)))
            if record.get("edit_shift") is not None:
                for j, value in enumerate(record["edit_shift"]):
                    log(f"{env}/edit_shift/{j}", rr.Scalars(float(value)))
            if imagined:
                rows = slice(b * n, (b + 1) * n)
                for key, frames in imagined.items():
                    self._log_image(f"{env}/imagined/chosen/{key}", frames[rows][chosen])
                for i, frame in enumerate(imagined[self.verifier_camera][rows]):
                    self._log_image(f"{env}/imagined/candidates/{i}", frame)
            self._log_paths(env, result, executed, b, n, chosen)
        for t in range(h):  # the executed actions, at the env steps they run
            self._set_time(episode, episode_step, offset=t)
            for b in range(batch):
                log(f"env{b}/action", rr.Scalars(executed[b, t].float().cpu().numpy()))
        self.frame += h
        self.stream.flush()

    def _decode(self, latents) -> dict[str, Tensor]:
        """Every candidate's imagined final frames (B * N rows) for the world model's image keys."""
        wm = self.world_model
        if latents is None or wm is None:
            return {}
        keys = image_keys_of(wm)
        decoded = wm.decode(latents, keys=keys)
        return {k: decoded[k] for k in keys}

    def _log_paths(self, env: str, result: SteeringResult, executed: Tensor, b: int, n: int, chosen: int):
        rr, log = self.rr, self.stream.log
        log(f"{env}/plan/executed", rr.LineStrips3D([_path(executed[b : b + 1])[0]], colors=[EXECUTED_RGB]))
        if result.candidates is None:
            return
        sel = self.codec.unnormalize_action
        paths = _path(sel(self.executed(result.candidates[b * n : (b + 1) * n])))
        log(
            f"{env}/plan/candidates",
            rr.LineStrips3D(list(paths), colors=[CANDIDATE_RGB] * n, labels=[str(i) for i in range(n)]),
        )
        log(f"{env}/plan/anchor", rr.LineStrips3D([paths[chosen]], colors=[ANCHOR_RGB]))
