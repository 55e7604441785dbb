import pytest
import torch
from diffusers import DDIMScheduler

from lerobot_vital.steering.editing import edit_actions, guided_denoise, make_edit_scheduler, unit_normalize

T, A = 16, 7


@pytest.fixture
def scheduler() -> DDIMScheduler:
    base = DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True)
    return make_edit_scheduler(dict(base.config), num_inference_steps=16)


def _unet(target: torch.Tensor):
    """An 'ideal' denoiser for a point mass at ``target``: eps = (x - sqrt(ab) target) / sqrt(1 - ab)."""

    def fn(x, t, sched):
        ab = sched.alphas_cumprod[t].view(-1, 1, 1)
        return (x - ab.sqrt() * target) / (1 - ab).sqrt()

    return fn


def test_unit_normalize_is_per_sample():
    g = torch.tensor([[3.0, 4.0], [0.0, 0.5]])
    out = unit_normalize(g)
    assert torch.allclose(out.norm(dim=1), torch.ones(2))
    assert torch.allclose(out[0], torch.tensor([0.6, 0.8]))


def test_k0_returns_anchor(scheduler):
    anchor = torch.rand(2, T, A) * 2 - 1
    out, rewards = edit_actions(
        scheduler, lambda x, t: torch.zeros_like(x), anchor, 0, torch.randn_like(anchor)
    )
    assert torch.equal(out, anchor) and rewards == []


def test_k_larger_than_schedule_raises(scheduler):
    anchor = torch.zeros(1, T, A)
    with pytest.raises(ValueError, match="edit_steps=17"):
        edit_actions(scheduler, lambda x, t: x, anchor, 17, anchor)


def test_lambda0_is_plain_sdedit(scheduler):
    """lambda = 0: x_K = add_noise(anchor) at the K-th-from-last timestep, then K unguided DDIM steps."""
    torch.manual_seed(0)
    anchor, noise = torch.rand(2, T, A) * 2 - 1, torch.randn(2, T, A)
    unet = _unet(torch.zeros(T, A))
    fn = lambda x, t: unet(x, t, scheduler)  # noqa: E731
    reward = lambda x0: -(x0**2).sum(dim=(1, 2))  # noqa: E731
    out, _ = edit_actions(scheduler, fn, anchor, 4, noise, reward_fn=reward, guidance_scale=0.0)
    ts = scheduler.timesteps[-4:]
    x = scheduler.add_noise(anchor, noise, ts[:1])
    for t in ts:
        x = scheduler.step(fn(x, torch.full((2,), int(t))), t, x).prev_sample
    assert torch.allclose(out, x, atol=1e-6)


def test_guidance_raises_reward_over_lambda0(scheduler):
    """Known differentiable reward: closeness to a goal; same noise, lambda 10 vs 0."""
    torch.manual_seed(0)
    data_mode, goal = torch.full((T, A), 0.3), torch.full((T, A), -0.2)
    fn = lambda x, t: _unet(data_mode)(x, t, scheduler)  # noqa: E731
    reward = lambda x0: -((x0 - goal) ** 2).sum(dim=(1, 2))  # noqa: E731
    anchor, noise = data_mode.expand(3, T, A).clone(), torch.randn(3, T, A)
    plain, _ = edit_actions(scheduler, fn, anchor, 4, noise, reward, 0.0)
    guided, trace = edit_actions(scheduler, fn, anchor, 4, noise, reward, 10.0)
    assert (reward(guided) > reward(plain)).all()
    assert len(trace) == 4
    # Full-schedule guidance (the tactile_guidance baseline) moves the same way.
    x_T = torch.randn(3, T, A)
    full_plain, _ = guided_denoise(scheduler, fn, x_T, scheduler.timesteps)
    full_guided, _ = guided_denoise(scheduler, fn, x_T, scheduler.timesteps, reward, 10.0)
    assert (reward(full_guided) > reward(full_plain)).all()


def test_guidance_works_inside_inference_mode(scheduler):
    fn = lambda x, t: torch.zeros_like(x)  # noqa: E731
    reward = lambda x0: x0.sum(dim=(1, 2))  # noqa: E731
    with torch.inference_mode():
        anchor = torch.zeros(1, T, A)
        out, rewards = edit_actions(scheduler, fn, anchor, 4, torch.zeros_like(anchor), reward, 10.0)
    assert out.sum() > 0 and all(torch.isfinite(torch.tensor(rewards)))
