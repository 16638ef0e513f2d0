import pytest
import torch
import torch.nn.functional as F

from otter_exp.pretrain.loss import multi_positive_loss


def test_reduces_to_clip_loss_with_one_positive():
    torch.manual_seed(0)
    img, txt = F.normalize(torch.randn(6, 8), dim=-1), F.normalize(torch.randn(6, 8), dim=-1)
    scale = torch.tensor(2.0)
    logits = scale.exp() * img @ txt.T
    labels = torch.arange(6)
    ref = 0.5 * (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels))
    got = multi_positive_loss(img, txt, scale, torch.eye(6, dtype=torch.bool))
    assert torch.allclose(got, ref, atol=1e-5)


def test_extra_positive_lowers_loss_and_bad_input_fails():
    torch.manual_seed(1)
    img, txt = F.normalize(torch.randn(4, 8), dim=-1), F.normalize(torch.randn(4, 8), dim=-1)
    eye = torch.eye(4, dtype=torch.bool)
    more = eye.clone()
    more[0, 1] = True
    s = torch.tensor(1.0)
    assert multi_positive_loss(img, txt, s, more) < multi_positive_loss(img, txt, s, eye)
    with pytest.raises(ValueError, match="at least one positive"):
        multi_positive_loss(img, txt, s, torch.zeros(4, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="does not match"):
        multi_positive_loss(img, txt, s, torch.eye(3, dtype=torch.bool))
