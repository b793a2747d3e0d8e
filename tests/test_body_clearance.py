"""The feet-only training env ends an episode on the body-floor contacts the full model sees."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from maroesl_jax.env import body_clearance as bc
from maroesl_jax.env import go2
from maroesl_jax.env.go2_model import load_mj_model
from maroesl_jax.env.params import EnvParams, no_randomization
from maroesl_jax.evaluation import sim2sim


def _random_pose(rng, model):
    q = np.zeros(model.nq)
    q[2] = rng.uniform(0.0, 0.35)
    roll, pitch, yaw = rng.uniform(-0.9, 0.9), rng.uniform(-0.9, 0.9), rng.uniform(-np.pi, np.pi)
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.array([roll, pitch, yaw]), "xyz")
    q[3:7] = quat
    lo, hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    q[7:] = rng.uniform(lo, hi)
    return q


def test_kinematic_check_equals_full_model_contacts_on_random_poses():
    from maroesl_jax.evaluation import cpu_models

    plant = cpu_models.our_plant("full")
    m = plant.model
    d = mujoco.MjData(m)
    ids = sim2sim.contact_ids(plant)
    shapes = bc.body_shapes(m)
    rng = np.random.default_rng(0)
    kinematic, contact = [], []
    for _ in range(400):
        d.qpos[:] = _random_pose(rng, m)
        mujoco.mj_forward(m, d)
        contact.append(sim2sim.foot_forces(m, d, ids)[1])
        kinematic.append(bool(bc.body_on_floor(shapes, d.xpos, d.xmat.reshape(-1, 3, 3))))
    kinematic, contact = np.array(kinematic), np.array(contact)
    assert 40 < contact.sum() < 360, "the poses should cover both cases"
    np.testing.assert_array_equal(kinematic, contact)
    # The CPU loop's NumPy path and the env's JAX path agree.
    xmat = d.xmat.reshape(-1, 3, 3)
    np.testing.assert_allclose(
        bc.lowest_points(shapes, d.xpos, xmat),
        np.asarray(bc.lowest_points(shapes, jnp.asarray(d.xpos), jnp.asarray(xmat))),
        atol=1e-6,
    )


def test_shapes_map_bodies_by_name_onto_the_checked_model():
    full, feet = load_mj_model("full"), load_mj_model("feet")
    np.testing.assert_array_equal(bc.body_shapes(full, target=feet).body_ids, bc.body_shapes(full).body_ids)
    with pytest.raises(ValueError, match="no bodies named"):
        bc.body_shapes(full, target=mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>"))


def _sitting(state):
    """Haunches on the floor: base at 0.14 m (above min_base_height), pitched 0.6 rad rear-down."""
    q = np.zeros(19)
    q[2] = 0.14
    q[3:7] = [np.cos(-0.3), 0.0, np.sin(-0.3), 0.0]
    q[7:] = np.tile([0.0, 1.4, -2.6], 4)
    data = state.data.replace(qpos=jnp.asarray(q, jnp.float32), qvel=jnp.zeros_like(state.data.qvel))
    return state.replace(data=data)


def test_sitting_on_the_haunches_ends_the_episode(go2_env):
    assert go2_env.params.body_floor_fall and go2_env.params.collision == "feet"
    lenient = go2.make_env(no_randomization(EnvParams(body_floor_fall=False)))
    out = {}
    for name, env in (("checked", go2_env), ("unchecked", lenient)):
        state = _sitting(go2.reset(env, jax.random.PRNGKey(0)))
        out[name] = jax.jit(lambda s, env=env: go2.step(env, s, jnp.zeros(12)))(state)
    assert float(out["checked"].terminated) == 1.0
    # Tilt and height alone do not catch it: this is what the feet-only model used to allow.
    assert float(out["unchecked"].terminated) == 0.0
    assert float(out["unchecked"].reward_state.base_height) > EnvParams().min_base_height
