import numpy as np
import pytest
import torch

from grasp_angle.model import AngleNet, decode_angle, encode_angle, in_channels


@pytest.mark.parametrize("kind,channels", [("rgb", 3), ("binary", 1)])
def test_output_shape(kind, channels):
    net = AngleNet(in_channels(kind)).eval()
    with torch.inference_mode():
        out = net(torch.zeros(5, channels, 50, 50))
    assert out.shape == (5, 2)
    assert sum(p.numel() for p in net.parameters()) < 500_000


def test_unknown_input_kind():
    with pytest.raises(ValueError, match="not one of rgb, binary"):
        in_channels("depth")


def test_decode_inverts_encode_over_the_whole_range():
    a = np.linspace(0, 180, 721, endpoint=False)
    back = decode_angle(encode_angle(a))
    assert back.min() >= 0 and back.max() < 180
    err = (back - a + 90) % 180 - 90
    assert np.abs(err).max() < 1e-4


def test_179_and_1_degrees_are_neighbours():
    t = encode_angle(np.array([179.0, 1.0, 0.0, 2.0, 90.0]))
    d_wrap = torch.dist(t[0], t[1])
    assert d_wrap == pytest.approx(torch.dist(t[2], t[3]).item(), abs=1e-6)
    assert d_wrap < 0.1 < torch.dist(t[0], t[4])
    # a and a + 180 are the same orientation
    assert torch.allclose(encode_angle(10.0), encode_angle(190.0), atol=1e-6)


def test_decode_ignores_scale_and_wraps_to_180():
    out = torch.tensor([[3.0, 0.0], [0.0, -0.2], [-1.0, -1e-9]])
    assert decode_angle(out) == pytest.approx([0.0, 135.0, 90.0], abs=1e-6)
