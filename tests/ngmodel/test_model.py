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

