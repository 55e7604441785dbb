import numpy as np
import pytest
import torch

from lerobot_vital.experiment.diagnostics import spearman
from lerobot_vital.verifiers import LatentProgressConfig, LatentProgressVerifier, load_visual_verifier
from lerobot_vital.verifiers.training import score_latent_sets, train_latent_progress

ORANGE, BLACK = "wipe the orange marks", "wipe the black marks"
CAM, GEL, STATE = "observation.images.front", "observation.images.gelsight", "observation.state"


def _verifier(text_dir: str, **kw) -> LatentProgressVerifier:
    torch.manual_seed(0)
    config = LatentProgressConfig(
        latent_keys=[CAM, GEL],
        num_tokens=4,
        latent_dim=3,
        state_dim=2,
        hidden_dim=32,
        dropout=0.0,
        text_encoder_path=text_dir,
        text_dim=32,
        **kw,
    )
    return LatentProgressVerifier(config)


def _imagined_sets(num_sets: int, n: int = 6, seed: int = 0):
    """Two-chunk imagined lookaheads whose progress depends on the goal: toward the orange marks it grows
    with the first chunk's state x and the final tactile tokens, toward the black ones with the final front
    tokens. Returns (per chunk key -> (S, N, ...), progress (S, N), texts)."""
    g = np.random.default_rng(seed)
    chunks = [
        {
            CAM: g.normal(size=(num_sets, n, 4, 3)).astype(np.float16),
            GEL: g.normal(size=(num_sets, n, 4, 3)).astype(np.float16),
            STATE: g.normal(size=(num_sets, n, 2)).astype(np.float16),
        }
        for _ in range(2)
    ]
    texts = [ORANGE if i % 2 else BLACK for i in range(num_sets)]
    orange = chunks[0][STATE][..., 0] + chunks[1][GEL].astype(np.float32).mean((2, 3))
    black = chunks[1][CAM].astype(np.float32).mean((2, 3))
    raw = np.where(np.array([t == ORANGE for t in texts])[:, None], orange, black)
    return chunks, (1 / (1 + np.exp(-2 * raw))).astype(np.float32), texts


def _mean_rank_correlation(scores: np.ndarray, progress: np.ndarray) -> float:
    return float(np.mean([spearman(s, p) for s, p in zip(scores, progress, strict=True)]))


def test_latent_progress_learns_to_rank_siblings_by_goal(tiny_text_encoder_dir):
    """Trained with the sibling ranking loss, the head orders held-out imagined candidates by their progress,
    through the goal's own inputs: an earlier chunk's state and tokens included."""
    train, train_progress, train_texts = _imagined_sets(200)
    held, held_progress, held_texts = _imagined_sets(60, seed=1)
    model = _verifier(tiny_text_encoder_dir)
    before = _mean_rank_correlation(score_latent_sets(model, held, held_texts), held_progress)
    losses = train_latent_progress(
        model, [train], train_progress, train_texts, steps=300, batch_sets=16, seed=0, show_progress=False
    )
    after = _mean_rank_correlation(score_latent_sets(model, held, held_texts), held_progress)
    assert np.mean(losses[-30:]) < np.mean(losses[:30])
    assert after > 0.8 > before + 0.3
    # the same latents under the rival goal are ranked by the other goal's progress, not this one's
    swapped = [BLACK if t == ORANGE else ORANGE for t in held_texts]
    assert _mean_rank_correlation(score_latent_sets(model, held, swapped), held_progress) < 0.4
    scores = score_latent_sets(model, held, held_texts)
    assert ((scores >= 0) & (scores <= 1)).all()


def test_latent_progress_round_trip_and_errors(tiny_text_encoder_dir, tmp_path):
    model = _verifier(tiny_text_encoder_dir)
    chunks, _, texts = _imagined_sets(4)
    model.set_normalization(
        [{k: torch.from_numpy(v).flatten(0, 1) for k, v in c.items()} for c in chunks], texts
    )
    trajectory = [{k: torch.from_numpy(v[0]).float() for k, v in c.items()} for c in chunks]
    scores = model.score_latents(trajectory, ORANGE)
    assert scores.shape == (6,)
    model.save_pretrained(tmp_path / "latent")
    loaded = load_visual_verifier(tmp_path / "latent")
    assert isinstance(loaded, LatentProgressVerifier) and loaded.num_chunks == 2
    torch.testing.assert_close(loaded.score_latents(trajectory, ORANGE), scores)
    with pytest.raises(TypeError, match="score_latents"):
        loaded.score(torch.rand(2, 3, 8, 8), ORANGE)
    with pytest.raises(ValueError, match="last 2 chunks"):
        loaded.score_latents(trajectory[1:], ORANGE)
    wrong = [dict(z, **{GEL: torch.rand(6, 16, 3)}) for z in trajectory]
    with pytest.raises(ValueError, match="observation.images.gelsight.*expected \\(B, 4, 3\\)"):
        loaded.score_latents(wrong, ORANGE)
    with pytest.raises(KeyError, match="observation.images.gelsight"):
        loaded.score_latents([{k: v for k, v in z.items() if k != GEL} for z in trajectory], ORANGE)
    with pytest.raises(ValueError, match="num_chunks must be >= 1"):
        LatentProgressConfig(num_chunks=0)
