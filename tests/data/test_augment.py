import pytest
import torch

from otter_exp.data.augment import Augment, AugmentParams


def _images(n=6, h=24, w=32):
    g = torch.Generator().manual_seed(0)
    return torch.randint(0, 256, (n, h, w, 3), generator=g, dtype=torch.uint8)


def test_shapes_dtype_and_reproducibility():
    aug = Augment(AugmentParams())
    x = _images().reshape(2, 3, 24, 32, 3)
    a = aug(x, torch.Generator().manual_seed(1))
    b = aug(x, torch.Generator().manual_seed(1))
    c = aug(x, torch.Generator().manual_seed(2))
    assert a.shape == x.shape and a.dtype == torch.uint8
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_identity_parameters_leave_images_nearly_unchanged():
    p = AugmentParams(crop_ratio=(1, 1), crop_scale=(1, 1), brightness=0, contrast=(1, 1),
                      saturation=(1, 1), hue=0)
    x = _images()
    y = Augment(p)(x, torch.Generator().manual_seed(0))
    assert (y.int() - x.int()).abs().max() <= 1


def test_each_jitter_changes_colour_statistics():
    x = torch.full((4, 8, 8, 3), 100, dtype=torch.uint8)
    x[..., 0] = 200
    only_b = AugmentParams(crop_scale=(1, 1), crop_ratio=(1, 1), contrast=(1, 1), saturation=(1, 1), hue=0)
    y = Augment(only_b)(x, torch.Generator().manual_seed(0)).float()
    shifts = (y - x.float()).mean((1, 2, 3))
    assert shifts.abs().max() > 3 and shifts.abs().max() <= 0.2 * 255 + 1
    only_hue = AugmentParams(crop_scale=(1, 1), crop_ratio=(1, 1), brightness=0, contrast=(1, 1),
                             saturation=(1, 1), hue=0.1)
    y = Augment(only_hue)(x, torch.Generator().manual_seed(0)).float()
    assert (y - x.float()).abs().max() > 5
    # A hue rotation keeps luma.
    luma = torch.tensor([0.299, 0.587, 0.114])
    assert ((y * luma).sum(-1) - (x.float() * luma).sum(-1)).abs().max() < 2


def test_bad_input_fails_clearly():
    with pytest.raises(ValueError, match="uint8"):
        Augment(AugmentParams())(torch.zeros(2, 8, 8, 3), torch.Generator())
    with pytest.raises(ValueError, match="crop_scale"):
        AugmentParams(crop_scale=(0.5, 1.5))
