import pytest
import torch

from ngmodel.model import Decoder, decoder_conf
from ngmodel.speed import FastDropout, dropout_mask, tune_allocator


def test_fast_dropout_rate_scale_and_gradient():
    torch.manual_seed(0)
    x = torch.ones(200, 1000, requires_grad=True)
    drop = FastDropout(0.2).train()
    y = drop(x)
    kept = y.detach() != 0
    assert abs(1 - kept.float().mean().item() - 51 / 256) < 0.003  # p quantised to 51/256
    assert torch.allclose(y.detach()[kept], torch.tensor(256 / 205))  # inverted scaling
    assert abs(y.detach().mean().item() - 1) < 0.01  # expectation unchanged
    y.sum().backward()
    assert torch.equal(x.grad, y.detach())  # d(x * mask)/dx = mask
    assert torch.equal(drop.eval()(x), x)  # identity in eval mode


def test_fast_dropout_is_seeded_by_torch_and_bf16():
    torch.manual_seed(3)
    a = dropout_mask((64, 64), 0.2, torch.bfloat16)
    torch.manual_seed(3)
    b = dropout_mask((64, 64), 0.2, torch.bfloat16)
    c = dropout_mask((64, 64), 0.2, torch.bfloat16)
    assert a.dtype == torch.bfloat16 and torch.equal(a, b) and not torch.equal(a, c)
    # masks of neighbouring elements are independent: no structure along rows
    m = (dropout_mask((4000, 2), 0.5, torch.float32) > 0).float()
    assert abs(torch.corrcoef(m.T)[0, 1].item()) < 0.05


def test_decoder_uses_torch_dropout_by_default_fast_by_name_and_bad_impl_is_named():
    """The default is the paper's exact nn.Dropout; the CPU experiments name FastDropout."""
    assert isinstance(Decoder(decoder_conf("paper")).drop, torch.nn.Dropout)
    assert isinstance(Decoder(decoder_conf("paper", dropout_impl="fast")).drop, FastDropout)
    with pytest.raises(ValueError, match="dropout_impl='cuda'"):
        Decoder(decoder_conf("paper", dropout_impl="cuda"))
    with pytest.raises(ValueError, match="dropout p=1.5"):
        FastDropout(1.5)


def test_tune_allocator_keeps_results_identical():
    torch.manual_seed(0)
    x = torch.randn(5000, 2000)
    before = (x @ x.T).sum()
    import platform

    if platform.libc_ver()[0] == "glibc":
        assert tune_allocator() is True
    assert torch.equal((x @ x.T).sum(), before)


def test_precision_auto_is_bf16_only_where_the_cpu_computes_it_natively(monkeypatch):
    from ngmodel import speed

    for amx, avx512_bf16, expected in ((True, False, "bf16-mixed"), (False, True, "bf16-mixed"),
                                       (False, False, "32-true")):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v, raising=False)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx512_bf16: v, raising=False)
        assert speed.resolve_precision("auto", "cpu") == expected
        assert speed.bf16_on(None) is (expected == "bf16-mixed")
        assert speed.resolve_precision("32-true", "cpu") == "32-true"  # a named precision stands
        assert speed.bf16_on(True) and not speed.bf16_on(False)
        with speed.autocast_bf16(None):
            y = torch.ones(4, 4) @ torch.ones(4, 4)
        assert y.dtype == (torch.bfloat16 if expected == "bf16-mixed" else torch.float32)
