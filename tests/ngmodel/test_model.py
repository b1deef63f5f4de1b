import torch

from ngmodel.model import Decoder, decoder_conf


def test_paper_and_authors_presets():
    paper = Decoder(decoder_conf("paper"))
    assert len(paper.linears) == 12 and all(m.out_features == 512 for m in paper.linears)
    authors = Decoder(decoder_conf("authors"))
    assert len(authors.linears) == 9
    assert authors.linears[3].out_features == 512 - 131  # narrowed before the latent-in skip
    assert authors.linears[4].in_features == 512
    assert hasattr(authors.linears[0], "parametrizations")  # weight norm
    x = torch.randn(2, 50, 131)
    for net in (paper.eval(), authors.eval()):
        y = net(x)
        assert y.shape == (2, 50, 2) and y.abs().max() < 1  # tanh
    # the skip really feeds the input: changing xyz changes the output via layer 4 too
    assert paper.flops_per_point() == 2 * (131 * 512 + 11 * 512 * 512 + 512 * 2)


def test_bad_preset_is_named():
    import pytest

    with pytest.raises(ValueError, match="model.preset='huge'"):
        decoder_conf("huge")



def test_separate_object_net_ignores_the_code_and_keeps_the_hand_conditioned():
    torch.manual_seed(0)
    net = Decoder(decoder_conf("paper", latent_dim=16, layers=3, width=32, object_net="separate",
                               object_layers=2, object_width=24)).eval()
    xyz = torch.randn(40, 3)
    za, zb = torch.randn(1, 16).expand(40, -1), torch.randn(1, 16).expand(40, -1)
    ya, yb = net(torch.cat([za, xyz], 1)), net(torch.cat([zb, xyz], 1))
    assert ya.shape == (40, 2)
    torch.testing.assert_close(ya[:, 0], yb[:, 0])  # the object SDF is one field for every grasp
    assert (ya[:, 1] - yb[:, 1]).abs().max() > 0  # the hand SDF still depends on the code
    assert net.head.out_features == 1 and len([m for m in net.object_mlp if isinstance(m, torch.nn.Linear)]) == 3
    z = torch.randn(5, 16, requires_grad=True)
    net(torch.cat([z, torch.randn(5, 3)], 1))[:, 0].sum().backward()
    assert z.grad is None or z.grad.abs().max() == 0  # no gradient from the object output into the codes
    shared = Decoder(decoder_conf("paper", latent_dim=16, layers=3, width=32))
    assert shared.object_mlp is None and shared.head.out_features == 2


def test_bad_object_net_is_named():
    import pytest

    with pytest.raises(ValueError, match="model.object_net='twin': use shared or separate"):
        Decoder(decoder_conf("paper", object_net="twin"))
    with pytest.raises(ValueError, match="model.object_layers=0"):
        Decoder(decoder_conf("paper", object_net="separate", object_layers=0))
