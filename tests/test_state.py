import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax._checks import check_finite, check_state
from gcf_jax._state import state_dim


@pytest.mark.parametrize("d", [1, 2, 5])
def test_split_merge_round_trip(d, getkey):
    x = jr.normal(getkey(), (2 * d + 1,))
    q, p, s = gcf.split(x)
    assert q.shape == (d,) and p.shape == (d,) and s.shape == ()
    np.testing.assert_array_equal(q, x[:d])
    np.testing.assert_array_equal(p, x[d : 2 * d])
    assert s == x[2 * d]
    np.testing.assert_array_equal(gcf.merge(q, p, s), x)


def test_split_merge_batched(getkey):
    x = jr.normal(getkey(), (4, 3, 5))
    q, p, s = gcf.split(x)
    assert q.shape == (4, 3, 2) and p.shape == (4, 3, 2) and s.shape == (4, 3)
    np.testing.assert_array_equal(gcf.merge(q, p, s), x)
    np.testing.assert_array_equal(jax.vmap(gcf.merge)(*jax.vmap(gcf.split)(x[0])), x[0])


def test_contact_form():
    x = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0])
    np.testing.assert_array_equal(gcf.contact_form(x), jnp.array([-3.0, -4.0, 0.0, 0.0, 1.0]))
    # eta applied to the Reeb direction d/ds is 1, to d/dp is 0.
    assert gcf.contact_form(x) @ jnp.eye(5)[4] == 1.0
    assert gcf.contact_form(x) @ jnp.eye(5)[2] == 0.0


@pytest.mark.parametrize("size, d", [(3, 1), (5, 2), (101, 50)])
def test_state_dim(size, d):
    assert state_dim(size) == d


@pytest.mark.parametrize("size", [0, 1, 2, 4, 6, 100])
def test_state_dim_rejects_bad_lengths(size):
    with pytest.raises(ValueError, match=r"`x` must be a state of shape \(2d\+1,\)"):
        state_dim(size)


@pytest.mark.parametrize("size", [2, 4, 6])
def test_check_state_rejects_even_length(size):
    with pytest.raises(ValueError, match=rf"`y`.*odd length.*got length {size}"):
        check_state(jnp.zeros(size), name="y")


def test_check_state_rejects_wrong_d():
    with pytest.raises(ValueError, match=r"`x` must have shape \(5,\) for d = 2"):
        check_state(jnp.zeros(7), d=2)


def test_check_state_rejects_batches_and_scalars():
    with pytest.raises(ValueError, match=r"one state of shape \(2d\+1,\), got shape \(2, 5\)"):
        check_state(jnp.zeros((2, 5)))
    with pytest.raises(ValueError, match=r"got shape \(\)"):
        check_state(jnp.float32(1.0))


def test_check_state_rejects_integers():
    with pytest.raises(ValueError, match="`x` must have a floating dtype"):
        check_state(jnp.arange(5))
    with pytest.raises(ValueError, match="floating dtype"):
        check_state([0, 1, 2])


def test_check_state_accepts_lists():
    x = check_state([0.0, 1.0, 2.0])
    assert x.shape == (3,) and jnp.issubdtype(x.dtype, jnp.floating)


def test_check_finite():
    x = jnp.array([0.0, 1.0, 2.0])
    np.testing.assert_array_equal(check_finite(x), x)
    for bad in (jnp.nan, jnp.inf, -jnp.inf):
        with pytest.raises(RuntimeError, match="`x` contains NaN or inf"):
            check_finite(x.at[1].set(bad))
    with pytest.raises(RuntimeError, match="`z` contains NaN or inf"):
        jax.block_until_ready(eqx.filter_jit(lambda y: check_finite(y, name="z"))(x.at[0].set(jnp.nan)))
