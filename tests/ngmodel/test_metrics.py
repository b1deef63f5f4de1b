import numpy as np
import pytest
import torch

from ngmodel.infer import sdf_samples_from_cloud
from ngmodel.metrics import chamfer_l1, chamfer_paper, retrieval


def test_chamfer_of_identical_clouds_is_zero_and_of_an_offset_its_square():
    rng = np.random.default_rng(0)
    a = rng.random((500, 3))
    assert chamfer_paper(a, a) == 0 and chamfer_l1(a, a) == 0
    # two far-apart points shifted by 0.1 along x: every nearest neighbour is the shifted copy
    p = np.array([[0.0, 0, 0], [5.0, 0, 0]])
    q = p + [0.1, 0, 0]
    assert chamfer_paper(p, q) == pytest.approx(2 * 0.01)
    assert chamfer_l1(p, q) == pytest.approx(0.1)
    assert chamfer_paper(p, np.zeros((0, 3))) == float("inf")


def test_retrieval_on_a_hand_built_case():
    # bank: 3 grasps; contact maps at L1 distances 1, 2, 4 from the query's
    phi_bank = np.array([[1.0, 0, 0, 0], [1.0, 1.0, 0, 0], [1.0, 1.0, 1.0, 1.0]])
    phi_q = np.array([[0.0, 0, 0, 0]])
    # latent: nearest is bank 1, farthest bank 0 (latent and contact disagree)
    z_bank = np.array([[3.0], [0.5], [2.0]])
    z_q = np.array([[0.0]])
    r = retrieval(z_q, z_bank, phi_q, phi_bank, ks=(1, 2))
    # similarity = 1 - d / max d = 1 - [1, 2, 4] / 4 = [0.75, 0.5, 0]
    assert r[1]["near_gt"] == pytest.approx(0.75) and r[1]["far_gt"] == pytest.approx(0.0)
    assert r[1]["near_z"] == pytest.approx(0.5) and r[1]["far_z"] == pytest.approx(0.75)
    assert r[2]["near_z"] == pytest.approx((0.5 + 0.0) / 2)
    # other hands only: a mask that hides bank 1
    r = retrieval(z_q, z_bank, phi_q, phi_bank, ks=(1,), mask=np.array([[True, False, True]]))
    assert r[1]["near_z"] == pytest.approx(0.0)
    # perfect agreement gives rank correlation 1
    r = retrieval(z_q, np.array([[1.0], [2.0], [4.0]]), phi_q, phi_bank)
    assert r["spearman"] == pytest.approx(1.0)


def test_sdf_samples_from_a_cloud_step_along_normals():
    pts = torch.tensor([[0.0, 0, 0]] * 10 + [[1.0, 0, 0]] * 10)
    nrm = torch.tensor([[0.0, 0, 1]] * 20)
    lab = torch.tensor([0] * 10 + [2] * 10)
    x, sdf = sdf_samples_from_cloud(pts, nrm, lab, eps=(0.01,))
    assert x.shape == (60, 3)
    obj = ~torch.isnan(sdf[:, 0])
    assert torch.allclose(sdf[obj, 0], x[obj, 2])  # SDF = height above the surface along the normal
    assert torch.isnan(sdf[obj, 1]).all() and (~torch.isnan(sdf[~obj, 1])).all()
    from ngmodel.errors import NgModelError

    with pytest.raises(NgModelError, match="3 points"):
        sdf_samples_from_cloud(pts[:3], nrm[:3], lab[:3])


def test_paper_protocol_floor_of_a_perfect_ball():
    """Interior queries of an exact ball (radius r) against its surface: E[(r - rho)^2] = r^2 / 10."""
    from ngmodel.evaluate import inside_chamfers, uniform_ball

    r = 0.5
    q = uniform_ball(200000, seed=3)
    sphere = np.random.default_rng(0).normal(size=(20000, 3))
    sphere = r * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    sd = np.linalg.norm(q, axis=1) - r
    out = inside_chamfers(q, sd, np.full(len(q), 1.0), sphere, sphere)
    assert out["cd_object"] == pytest.approx(1e3 * r**2 / 10, rel=0.05)
    assert out["cd_hand"] == float("inf")  # no query inside the "hand": undefined, not 0


def test_latent_gap_is_one_for_queries_drawn_like_the_bank_and_large_off_it():
    from ngmodel.metrics import latent_gap

    rng = np.random.default_rng(0)
    bank = rng.normal(size=(200, 8))
    near = latent_gap(rng.normal(size=(50, 8)), bank)
    assert 0.7 < near["ratio"] < 1.4
    off = latent_gap(rng.normal(size=(50, 8)) + 5.0, bank)
    assert off["ratio"] > 3 and off["query_norm"] > off["bank_norm"]
    assert np.isnan(latent_gap(bank[:3], bank[:1])["ratio"])  # one bank code: no leave-one-out distance


def test_mcnemar_exact_counts_discordant_pairs_and_gives_the_binomial_p():
    from ngmodel.metrics import mcnemar_exact

    a = np.array([1, 1, 0, 0, 1, 0, 0, 0, 1, 1], bool)
    b = np.array([1, 1, 1, 1, 1, 1, 1, 0, 0, 1], bool)
    m = mcnemar_exact(a, b)  # A only: trial 8; B only: trials 2, 3, 5, 6
    assert (m["a_only"], m["b_only"]) == (1, 4)
    assert m["p_value"] == pytest.approx(2 * (1 + 5) / 32)  # 2 * P[X <= 1], X ~ Bin(5, 1/2)
    assert mcnemar_exact(a, a)["p_value"] == 1.0
    assert mcnemar_exact(np.zeros(12, bool), np.ones(12, bool))["p_value"] == pytest.approx(2 / 4096)
    with pytest.raises(ValueError, match="paired outcomes"):
        mcnemar_exact(a, b[:5])


@pytest.mark.parametrize("a_only,b_only", [(0, 0), (1, 4), (3, 11), (7, 7), (0, 9)])
def test_mcnemar_p_is_scipys_two_sided_binomial_test(a_only, b_only):
    from scipy.stats import binomtest

    from ngmodel.metrics import mcnemar_p

    want = binomtest(b_only, a_only + b_only, 0.5).pvalue if a_only + b_only else 1.0
    assert mcnemar_p(a_only, b_only) == pytest.approx(want)


def test_contact_precision_recall_within_a_radius():
    from ngmodel.metrics import contact_precision_recall

    true = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]])
    pred = np.array([[0.005, 0, 0], [0.1, 0.004, 0], [0.5, 0, 0]])  # two near true points, one far away
    p, r = contact_precision_recall(pred, true, 0.01)
    assert (p, r) == (pytest.approx(2 / 3), pytest.approx(2 / 4))
    p, r = contact_precision_recall(np.zeros((0, 3)), true, 0.01)
    assert np.isnan(p) and r == 0.0
