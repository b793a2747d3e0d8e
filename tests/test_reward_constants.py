"""A reward's module-level floats as program inputs (rewards.constants): same values, shared programs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from maroesl_jax.env.reward_state import random_reward_state
from maroesl_jax.gait import GaitSpec
from maroesl_jax.rewards import compile_reward
from maroesl_jax.rewards.relabel import relabel_flat, stack_rewards
from maroesl_jax.rewards.templates import reward_source


@pytest.fixture(scope="module")
def templates():
    return {g: compile_reward(reward_source(GaitSpec.for_gait(g))) for g in ("trot", "bound")}


@pytest.fixture(scope="module")
def batch():
    return random_reward_state(jax.random.PRNGKey(3), 32)


def test_template_floats_are_lifted_and_give_the_same_reward(templates, batch):
    r = templates["bound"]
    assert {"GAIT_OFFSETS", "DUTY", "STRIDE_HZ", "SCALES"} <= set(r.constants.names)
    total, comps = r(batch)
    total2, comps2 = jax.jit(r.call_with)(jnp.asarray(r.constants.vector), batch)
    np.testing.assert_allclose(total2, total, rtol=1e-6, atol=1e-7)
    for name in comps:
        np.testing.assert_allclose(comps2[name], comps[name], rtol=1e-6, atol=1e-7)


def _program(stacked, batch, table):
    return relabel_flat.lower(batch, table, stacked=stacked, chunk=32, with_components=True).as_text(
        debug_info=False
    )


def test_two_skills_from_one_template_lower_to_one_program(templates, batch):
    trot, bound = stack_rewards(templates["trot"]), stack_rewards(templates["bound"])
    assert not np.array_equal(trot.constant_table(), bound.constant_table())
    same = [_program(s, batch, jnp.asarray(s.constant_table())) for s in (trot, bound)]
    assert same[0] == same[1]
    # With the constants baked in (the old way), the programs differ: the check above can fail.
    baked = [
        jax.jit(lambda s, st=st: st.all(s)).lower(batch).as_text(debug_info=False) for st in (trot, bound)
    ]
    assert baked[0] != baked[1]


def test_helpers_beside_compute_reward_read_the_lifted_values(batch):
    src = """
GAIN = 2.0


def scaled(x):
    return GAIN * x


def compute_reward(s):
    term = scaled(s.base_height)
    return term, {"height": term}
"""
    r = compile_reward(src)
    assert r.constants.names == ("GAIN",)
    total, _ = r.call_with(jnp.asarray([3.0]), batch)
    np.testing.assert_allclose(total, 3.0 * batch.base_height, rtol=1e-6)
    np.testing.assert_allclose(r(batch)[0], 2.0 * batch.base_height, rtol=1e-6)


def test_code_that_needs_a_concrete_float_keeps_it_baked(batch):
    src = """
DUTY = 0.6


def compute_reward(s):
    if DUTY > 0.5:
        term = s.base_height
    else:
        term = -s.base_height
    return term, {"height": term}
"""
    r = compile_reward(src)
    assert len(r.constants) == 0
    np.testing.assert_allclose(r.call_with(jnp.zeros(1), batch)[0], batch.base_height)


def test_a_dict_keeps_its_order_when_lifted(batch):
    # jax.tree would sort the keys; reward code may weight terms by W.values() in written order.
    src = """
W = {"z_height": 2.0, "a_speed": 0.01}


def compute_reward(s):
    terms = jnp.stack([s.base_height, s.base_lin_vel[:, 0]], axis=-1)
    weights = jnp.stack(list(W.values()))
    total = jnp.sum(terms * weights, axis=-1)
    return total, {"weighted": total}
"""
    r = compile_reward(src)
    assert r.constants.names == ("W",)
    np.testing.assert_allclose(r.call_with(jnp.asarray(r.constants.vector), batch)[0], r(batch)[0], rtol=1e-6)
