"""Tests of keys_rl.nn.wave_uniforms: a wave's uniform numbers do not depend on the wave's length."""

import pytest
import torch

from keys_rl.nn import WaveUniforms

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


def test_a_waves_numbers_and_the_generator_after_it_do_not_depend_on_how_long_the_wave_lasted():
    """WaveUniforms draws steps x rows at a wave's first call: a wave of 2 steps and one of 5 leave the generator in
    the same state; outside a wave, and past its steps, it draws per call (the default sampler's numbers)."""

    def waves(lengths, generators=None):
        u, out = WaveUniforms(6, generators, None if generators is None else 2), []
        for n in lengths:
            u.new_wave()
            out.append(torch.stack([u(4 if generators else 3, torch.float32, "cpu") for _ in range(n)]))
        return out

    torch.manual_seed(0)
    short = waves([2, 6])
    torch.manual_seed(0)
    long = waves([5, 6])
    assert torch.equal(short[0], long[0][:2]) and torch.equal(short[1], long[1])
    gens = lambda: [torch.Generator().manual_seed(s) for s in (1, 2)]  # noqa: E731
    a, b = waves([1, 3], gens()), waves([6, 3], gens())
    assert torch.equal(a[1], b[1])
    torch.manual_seed(0)
    u = WaveUniforms(2)
    per_call = torch.stack([u(3, torch.float32, "cpu") for _ in range(2)])  # no wave started
    u.new_wave()
    in_wave = torch.stack([u(3, torch.float32, "cpu") for _ in range(3)])  # the third call is past the wave
    torch.manual_seed(0)
    assert torch.equal(per_call, torch.rand(2, 3, 1))
    assert torch.equal(in_wave[:2], torch.rand(2, 3, 1)) and torch.equal(in_wave[2], torch.rand(3, 1))
