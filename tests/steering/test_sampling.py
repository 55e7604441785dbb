import torch

from lerobot_vital.steering.sampling import gather_candidates, normalize_across_candidates, select_best


def test_select_best_is_rowwise_argmax():
    scores = torch.tensor([[0.1, 0.9, 0.3], [0.5, 0.2, 0.7]])
    assert select_best(scores).tolist() == [1, 2]


def test_normalize_across_candidates():
    out = normalize_across_candidates(torch.tensor([[1.0, 3.0, 2.0], [5.0, 5.0, 5.0]]))
    assert torch.allclose(out[0], torch.tensor([0.0, 1.0, 0.5]))
    assert torch.equal(out[1], torch.zeros(3))


def test_naive_fusion_can_pick_a_candidate_best_at_neither():
    visual = torch.tensor([[0.90, 0.10, 0.80]])
    tactile = torch.tensor([[-0.9, 0.9, 0.6]])  # different scales: normalisation makes them comparable
    fused = normalize_across_candidates(visual) + normalize_across_candidates(tactile)
    assert select_best(fused).item() == 2


def test_gather_candidates():
    cands = torch.arange(2 * 3 * 2).view(6, 2)
    out = gather_candidates(cands, torch.tensor([2, 0]), 3)
    assert out.tolist() == [[4, 5], [6, 7]]
