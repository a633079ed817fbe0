"""The JAX <-> torch bridge: zero copy, values, dtypes, pytrees, non-contiguous tensors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from chronogem import bridge


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.int32, jnp.uint8, jnp.bool_])
def test_jax_to_torch_shares_memory(dtype) -> None:
    x = (jnp.arange(24).reshape(2, 3, 4) % 3).astype(dtype)
    t = bridge.to_torch(x)
    assert isinstance(t, torch.Tensor) and tuple(t.shape) == (2, 3, 4)
    assert t.data_ptr() == x.unsafe_buffer_pointer()
    np.testing.assert_array_equal(t.numpy(), np.asarray(x))


@pytest.mark.parametrize("dtype", [torch.float32, torch.int32, torch.bool])
def test_torch_to_jax_shares_memory(dtype) -> None:
    t = (torch.arange(24).reshape(4, 6) % 3).to(dtype)
    x = bridge.to_jax(t)
    assert isinstance(x, jax.Array) and x.shape == (4, 6)
    assert x.unsafe_buffer_pointer() == t.data_ptr()
    np.testing.assert_array_equal(np.asarray(x), t.numpy())


def test_a_placement_on_another_device_moves_the_tensor_there() -> None:
    """The actions of a learner on one device for envs placed on another (a CPU learner, JAX on a GPU)
    arrive on the envs' device, where the jitted step can take them; a placement already met shares
    memory."""
    from chronogem.envs import batch_placement

    if len(jax.devices()) < 2:
        pytest.skip("needs two JAX devices (chronogem asks for one per CPU core)")
    t = torch.arange(8, dtype=torch.float32).reshape(4, 2)
    here, there = batch_placement(4, [jax.devices()[0]]), batch_placement(4, [jax.devices()[1]])
    moved = bridge.to_jax(t, there)
    assert moved.devices() == {jax.devices()[1]}
    np.testing.assert_array_equal(np.asarray(moved), t.numpy())
    assert bridge.to_jax(t, here).unsafe_buffer_pointer() == t.data_ptr()
    both = bridge.to_jax(t, batch_placement(4, jax.devices()[:2]))
    assert both.devices() == set(jax.devices()[:2])


def test_64_bit_tensors_keep_their_values() -> None:
    """Without jax_enable_x64, JAX stores int64 as int32: a copy, but the values survive."""
    t = torch.arange(-5, 5, dtype=torch.int64)
    np.testing.assert_array_equal(np.asarray(bridge.to_jax(t)), t.numpy())


def test_round_trip_of_a_pytree() -> None:
    tree = {"obs": jnp.ones((5, 3)), "nested": (jnp.arange(4), jnp.zeros((2, 2), jnp.float32))}
    back = bridge.to_jax(bridge.to_torch(tree))
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(tree)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(tree)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def test_non_contiguous_tensors_are_correct() -> None:
    base = torch.arange(60, dtype=torch.float32).reshape(3, 4, 5)
    for view in (base.transpose(0, 2), base[:, ::2, 1:], base.permute(1, 0, 2)[:, 1:]):
        assert not view.is_contiguous() or view.storage_offset() != 0
        np.testing.assert_array_equal(np.asarray(bridge.to_jax(view)), view.numpy())


def test_tensors_that_require_grad_are_detached() -> None:
    t = torch.randn(3, 2, requires_grad=True)
    np.testing.assert_allclose(np.asarray(bridge.to_jax(t)), t.detach().numpy())


def test_results_of_jitted_code_cross_over() -> None:
    """A jitted JAX result handed to torch and back is usable by both, in both directions."""
    f = jax.jit(lambda a: jnp.tanh(a) * 2.0)
    x = f(jnp.linspace(-1, 1, 8).reshape(2, 4))
    t = bridge.to_torch(x) + 1.0
    y = f(bridge.to_jax(t))
    np.testing.assert_allclose(np.asarray(y), np.tanh(np.asarray(x) + 1.0) * 2.0, rtol=1e-6)
