"""Rectified flow: the Euler sampler, the training target, and recovery of a bimodal distribution."""

import pytest
import torch
import torch.nn as nn
from contact_policy_stores import one_thread  # noqa: F401  (fixture)

from contact_policy import flow

pytestmark = pytest.mark.usefixtures("one_thread")


def test_euler_follows_a_constant_field_exactly():
    noise = torch.randn(5, 3, 2)
    data = torch.randn(5, 3, 2)
    # The rectified-flow field of a single pair is constant: a^1 - a^0; Euler from k=1 lands on a^0.
    out = flow.euler_sample(lambda x, k: noise - data, noise, steps=7)
    torch.testing.assert_close(out, data, atol=1e-5, rtol=0)


def test_euler_times_run_from_one_towards_zero():
    times = flow.euler_times(4)
    assert times.tolist() == [1.0, 0.75, 0.5, 0.25]


def test_interpolation_is_the_linear_path():
    data, noise = torch.zeros(2, 4), torch.ones(2, 4)
    a = flow.interpolate(data, noise, torch.tensor([0.0, 0.25]))
    assert a[0].eq(0).all() and a[1].eq(0.25).all()


class _Field(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(2, 128), nn.SiLU(), nn.Linear(128, 128), nn.SiLU(), nn.Linear(128, 1))

    def forward(self, x, k):
        return self.net(torch.cat([x, k[:, None]], dim=-1))


def test_flow_recovers_both_modes():
    generator = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    centers = torch.tensor([-1.0, 1.0])
    field = _Field()
    optimizer = torch.optim.Adam(field.parameters(), lr=3e-3)
    for _ in range(1500):
        data = centers[torch.randint(0, 2, (256,), generator=generator)][:, None]
        data = data + 0.05 * torch.randn(data.shape, generator=generator)
        loss = flow.flow_matching_loss(field, data, generator)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        samples = flow.euler_sample(field, torch.randn(2048, 1, generator=generator), steps=20)[:, 0]
    left, right = (samples < 0).float().mean(), (samples > 0).float().mean()
    assert 0.4 < left < 0.6 and 0.4 < right < 0.6
    assert abs(samples[samples > 0].mean() - 1.0) < 0.1
    assert abs(samples[samples < 0].mean() + 1.0) < 0.1
    # Few samples between the modes: the flow does not average them.
    assert (samples.abs() < 0.5).float().mean() < 0.05
