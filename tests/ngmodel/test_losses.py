import pytest
import torch

from ngmodel.losses import clamped_l1, latent_prior, sample_triplets, variable_margin_triplet


def test_clamped_l1_clamps_both_sides():
    pred = torch.tensor([0.0, 0.2, -0.01, 0.03])
    target = torch.tensor([0.01, 0.5, -0.3, 0.03])
    # |0 - 0.01| + |0.05 - 0.05| + |-0.01 - (-0.05)| + 0 = 0.05 -> mean 0.0125
    assert torch.isclose(clamped_l1(pred, target, 0.05), torch.tensor(0.0125))
    assert clamped_l1(target, target) == 0
    # far on the right side: no loss; an overshoot past the band for a near target: full distance
    assert clamped_l1(torch.tensor([0.3]), torch.tensor([0.9])) == 0
    assert clamped_l1(torch.tensor([-0.3]), torch.tensor([-0.9])) == 0
    p = torch.tensor([0.3], requires_grad=True)
    loss = clamped_l1(p, torch.tensor([0.01]))
    assert torch.isclose(loss, torch.tensor(0.29))
    loss.backward()
    assert p.grad.item() == 1.0  # never a dead gradient where the prediction is wrong


def test_triplets_are_three_distinct_scenes():
    t = sample_triplets(5, 2000, torch.Generator().manual_seed(0))
    assert t.min() >= 0 and t.max() < 5
    assert (t[:, 0] != t[:, 1]).all() and (t[:, 0] != t[:, 2]).all() and (t[:, 1] != t[:, 2]).all()
    assert len(torch.unique(t[:, 2])) == 5  # every scene can be the third


def test_margin_is_the_contact_distance_gap_and_always_positive():
    phi = torch.tensor([[0.0, 0.0], [0.0, 1.0], [0.0, 3.0]])  # anchor 0: scene 1 closer (1) than scene 2 (3)
    z = torch.zeros(3, 2)
    for trip in ([[0, 1, 2]], [[0, 2, 1]]):  # either order: the positive is the closer contact map
        loss, margin = variable_margin_triplet(z, phi, torch.tensor(trip))
        assert torch.allclose(margin, torch.tensor([2.0]))
        assert torch.isclose(loss, torch.tensor(2.0))  # equal codes: the loss is the margin


def test_zero_loss_once_the_order_beats_the_margin():
    phi = torch.tensor([[0.0], [1.0], [3.0]])
    z = torch.tensor([[0.0], [0.5], [3.0]])  # d(a,p) = 0.5, d(a,n) = 3 > 0.5 + margin 2
    loss, _ = variable_margin_triplet(z, phi, torch.tensor([[0, 1, 2], [0, 2, 1]]))
    assert loss == 0
    z_bad = torch.tensor([[0.0], [3.0], [0.5]])  # the order reversed: positive loss 3 - 0.5 + 2
    loss, _ = variable_margin_triplet(z_bad, phi, torch.tensor([[0, 1, 2]]))
    assert torch.isclose(loss, torch.tensor(4.5))


def test_ties_carry_no_order_and_are_dropped():
    phi = torch.tensor([[0.0], [1.0], [-1.0]])
    loss, margin = variable_margin_triplet(torch.randn(3, 4, requires_grad=True), phi, torch.tensor([[0, 1, 2]]))
    assert (margin == 0).all() and loss == 0
    loss.backward()  # still differentiable (no crash when the triplet term is empty)


def test_latent_prior():
    z = torch.full((4, 2), 0.01)
    assert torch.isclose(latent_prior(z, 0.01), torch.tensor(2.0))


def test_inside_recall_counts_inside_samples_predicted_inside():
    from ngmodel.losses import inside_recall

    target = torch.tensor([-0.02, -0.01, -0.003, 0.01, 0.05])
    assert float(inside_recall(torch.tensor([-0.01, 0.001, -0.001, -0.2, 0.04]), target)) == pytest.approx(2 / 3)
    # an output floored at zero has a small L1 near a thin hand but no interior at all
    assert float(inside_recall(torch.tensor([0.0004, 0.0004, 0.0004, 0.01, 0.05]), target)) == 0.0
    assert torch.isnan(inside_recall(torch.zeros(3), torch.ones(3)))


def test_clamp_both_is_deepsdf_and_bad_names_are_refused():
    """loss.clamp=both (the paper's): an overshoot past the band for a near target has no gradient."""
    p = torch.tensor([0.3], requires_grad=True)
    loss = clamped_l1(p, torch.tensor([0.01]), 0.05, clamp="both")
    assert torch.isclose(loss, torch.tensor(0.04))
    loss.backward()
    assert p.grad.item() == 0.0
    pred, target = torch.tensor([0.0, 0.02, -0.04]), torch.tensor([0.01, 0.03, -0.02])
    assert torch.isclose(clamped_l1(pred, target, clamp="both"), clamped_l1(pred, target))  # equal in the band
    with pytest.raises(ValueError, match="loss.clamp='abs'"):
        clamped_l1(pred, target, clamp="abs")
