import numpy as np
import pytest
import torch

from torchrl_hgg.normalizer import RunningNormalizer


def test_statistics_match_numpy_over_updates():
    gen = torch.Generator().manual_seed(0)
    chunks = [3.0 + 2.0 * torch.randn(n, 4, generator=gen) for n in (5, 17, 64)]
    for chunk in chunks:
        chunk[:, 3] = 7.0  # a constant coordinate: std floors at eps
    norm = RunningNormalizer(4)
    for chunk in chunks:
        norm.update(chunk.reshape(-1, 1, 4))  # any leading shape
    data = torch.cat(chunks).double().numpy()
    std = np.sqrt(np.maximum(1e-4, data.var(axis=0)))
    assert int(norm.count) == len(data)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(norm.std.numpy(), std, rtol=1e-5)
    assert norm.std[3].item() == pytest.approx(1e-2)
    x = torch.tensor([[3.0, 3.0, 3.0, 7.0]])
    expected = np.clip((x.numpy() - data.mean(axis=0)) / std, -5, 5)
    np.testing.assert_allclose(norm(x).numpy(), expected, rtol=1e-5, atol=1e-6)


def test_clip_and_identity_before_updates():
    norm = RunningNormalizer(2, clip=5.0)
    x = torch.tensor([[0.3, -7.0]])
    assert torch.equal(norm(x), torch.tensor([[0.3, -5.0]]))
    norm.update(torch.tensor([[0.0, 0.0], [0.0, 0.0]]))
    assert torch.equal(norm(torch.tensor([[1.0, -0.02]])), torch.tensor([[5.0, -2.0]]))


def test_float64_sums_keep_precision():
    norm = RunningNormalizer(1)
    for _ in range(20):
        norm.update(
            torch.full((50_000, 1), 1000.0) + torch.tensor([[0.5], [-0.5]]).repeat(25_000, 1)
        )
    assert norm.mean.item() == pytest.approx(1000.0)
    assert norm.std.item() == pytest.approx(0.5, rel=1e-4)


def test_state_dict_round_trip_and_inplace_buffers():
    norm = RunningNormalizer(3)
    mean_ref = norm.mean
    norm.update(torch.randn(10, 3))
    assert norm.mean is mean_ref  # updated in place: holders of the buffer see new stats
    assert set(norm.state_dict()) == {"sum", "sumsq", "count", "mean", "std"}
    other = RunningNormalizer(3)
    other.load_state_dict(norm.state_dict())
    x = torch.randn(4, 3)
    assert torch.equal(other(x), norm(x))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"size": 0}, "size"), ({"size": 3, "eps": 0.0}, "eps"), ({"size": 3, "clip": -1}, "clip")],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RunningNormalizer(**kwargs)


def test_wrong_width_raises():
    with pytest.raises(ValueError, match="last dimension 3"):
        RunningNormalizer(3).update(torch.zeros(2, 4))


def test_device_argument():
    norm = RunningNormalizer(3, device="meta")
    assert {buffer.device.type for buffer in norm.buffers()} == {"meta"}
