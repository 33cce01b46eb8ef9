import pytest
import torch

from grasp_angle.model import AngleNet, in_channels, make_model_id, save_checkpoint


@pytest.fixture
def make_ckpt(tmp_path):
    """Write a small untrained checkpoint of one input kind and return its path."""

    def make(kind="rgb", name=None, seed=0, **kw):
        torch.manual_seed(seed)
        net = AngleNet(in_channels(kind))
        path = tmp_path / (name or f"{kind}-{seed}.pt")
        save_checkpoint(path, net, kind, make_model_id(kind, net), **kw)
        return path

    return make
