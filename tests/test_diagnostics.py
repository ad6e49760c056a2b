import torch
import torch.nn.functional as F
from torch import nn

from qfaap.attack.ceiling import hand_pixel_attack, soft_region_max


class BoxBlurQuality(nn.Module):
    """Quality = a 9×9 box blur of the grey image: each pixel's quality depends on its neighbours."""

    def __init__(self):
        super().__init__()
        self.kernel = nn.Parameter(torch.full((1, 1, 9, 9), 1 / 81))

    def forward(self, rgb, depth=None):
        q = F.conv2d(rgb.mean(1, keepdim=True), self.kernel, padding=4)
        z = torch.zeros_like(q)
        return q, z, z, z


def _scene():
    torch.manual_seed(0)
    rgb = torch.rand(1, 3, 32, 32) * 0.2 + 0.4
    hand = torch.zeros(1, 1, 32, 32, dtype=torch.bool)
    hand[..., 10:20, 10:20] = True
    ring = torch.zeros_like(hand)  # the columns just left and right of the hand, where it weighs a third
    ring[..., 10:20, 9] = True
    ring[..., 10:20, 20] = True
    far = torch.zeros_like(hand)
    far[..., 26:, 26:] = True
    return rgb, hand, ring, far


def test_soft_region_max_bounds_and_empty_region():
    v = torch.tensor([0.1, 0.5, 0.9, 0.3]).view(1, 1, 2, 2)
    region = torch.tensor([True, True, False, True]).view(1, 1, 2, 2)
    s = soft_region_max(v, region, 0.01)
    # logsumexp lies between the hard max and max + T·log(n)
    assert 0.5 <= float(s) <= 0.5 + 0.01 * torch.log(torch.tensor(3.0)) + 1e-6
    assert float(soft_region_max(v, torch.zeros_like(region), 0.01)) == 0.0


def test_attack_changes_only_the_hand_and_stays_in_range():
    rgb, hand, ring, _ = _scene()
    model = BoxBlurQuality()
    out = hand_pixel_attack(model, rgb, hand, ring, steps=5, generator=torch.Generator().manual_seed(1))
    assert torch.equal(out[:, :, ~hand[0, 0]], rgb[:, :, ~hand[0, 0]])
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    assert not torch.equal(out, rgb)
    assert model.kernel.grad is None  # the model's weights get no gradient


def test_attack_suppresses_the_ring_and_promotes_on_request():
    rgb, hand, ring, far = _scene()
    model = BoxBlurQuality()

    def ring_max(x):
        with torch.no_grad():
            return float(model(x)[0][ring].max())

    suppressed = hand_pixel_attack(model, rgb, hand, ring, steps=60, lr=0.1,
                                   generator=torch.Generator().manual_seed(1))
    # the best the hand can do for a blur is to go black: the ring's maximum falls well below the frame's
    assert ring_max(suppressed) < ring_max(rgb) - 0.05
    assert float(suppressed[:, :, hand[0, 0]].mean()) < 0.1
    # promoting the ring instead (suppressing a far region the hand cannot reach) brightens the hand
    promoted = hand_pixel_attack(model, rgb, hand, far, ring, steps=60, lr=0.1,
                                 generator=torch.Generator().manual_seed(1))
    assert ring_max(promoted) > ring_max(rgb) + 0.05
    assert float(promoted[:, :, hand[0, 0]].mean()) > 0.9
