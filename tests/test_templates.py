"""Built-in reward templates: they compile, their terms mean what they say, and they differ."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from maroesl_jax.env.reward_state import random_reward_state
from maroesl_jax.gait import GAIT_NAMES, GaitSpec
from maroesl_jax.rewards.compiler import compile_reward
from maroesl_jax.rewards.dynamic_checks import standing_reward_state
from maroesl_jax.rewards.gait_metrics import contacts_from_spec
from maroesl_jax.rewards.helpers import phase_contact_target, swing_height_target
from maroesl_jax.rewards.templates import DEFAULT_WEIGHTS, TERM_NAMES, RewardWeights, reward_source

DT = 0.02
N = 100  # one batch size everywhere: eager jnp ops compile once per shape (2 s of gait at DT)


@pytest.fixture(scope="module")
def gait_fns():
    return {g: compile_reward(reward_source(GaitSpec.for_gait(g))) for g in GAIT_NAMES}


def test_every_gait_template_compiles_with_every_nonzero_term(gait_fns):
    from maroesl_jax.rewards.templates import default_weights

    for g, fn in gait_fns.items():
        assert set(fn.component_names) == set(default_weights(GaitSpec.for_gait(g)).terms())
    assert set(gait_fns["trot"].component_names) == set(TERM_NAMES)


def test_source_shows_the_spec_numbers():
    spec = GaitSpec.for_gait("bound", stride_hz=2.75, duty=0.4, base_height=0.28, foot_clearance=0.1)
    src = reward_source(spec)
    for line in (
        "GAIT_OFFSETS = (0.0, 0.0, 0.5, 0.5)",
        "DUTY = 0.4",
        "TARGET_HEIGHT = 0.28",
        "CLEARANCE = 0.1",
        "STRIDE_HZ = 2.75",
        "'gait_contact': 1.5",
    ):
        assert line in src, line


def test_components_are_dt_times_scale_times_term_and_sum_to_total(gait_fns):
    s = random_reward_state(jax.random.PRNGKey(0), N)
    total, comps = gait_fns["trot"](s)
    np.testing.assert_allclose(total, sum(comps.values()), rtol=1e-5, atol=1e-7)
    # Hand-computed terms: base height and action rate.
    h = (np.asarray(s.base_height) - GaitSpec.for_gait("trot").base_height) ** 2
    np.testing.assert_allclose(comps["base_height"], DT * DEFAULT_WEIGHTS.base_height * h, rtol=1e-5)
    rate = np.sum((np.asarray(s.action) - np.asarray(s.last_action)) ** 2, -1)
    np.testing.assert_allclose(comps["action_rate"], DT * DEFAULT_WEIGHTS.action_rate * rate, rtol=1e-5)
    assert np.all(np.asarray(comps["tracking_lin_vel"]) > 0) and np.all(np.asarray(comps["orientation"]) <= 0)


def test_weights_and_specs_make_different_candidates():
    trot = GaitSpec.for_gait("trot")
    sources = {
        reward_source(trot),
        reward_source(GaitSpec.for_gait("pace")),
        reward_source(trot, DEFAULT_WEIGHTS.replace(gait_contact=3.0)),
        reward_source(GaitSpec.for_gait("trot", stride_hz=3.0)),
    }
    assert len(sources) == 4
    fns = {compile_reward(src).digest for src in sources}
    assert len(fns) == 4


def test_zero_weight_drops_the_term_and_clip_at_zero_clips():
    w = RewardWeights(
        torques=0.0,
        joint_limits=0.0,
        tracking_lin_vel=0.0,
        tracking_ang_vel=0.0,
        gait_contact=0.0,
        clip_at_zero=True,
    )
    src = reward_source(GaitSpec.for_gait("pace"), w)
    assert "torques" not in src and "joint_mid" not in src and "jnp.maximum(total, 0.0)" in src
    fn = compile_reward(src)
    assert "torques" not in fn.component_names
    total, comps = fn(random_reward_state(jax.random.PRNGKey(1), N))
    assert np.all(np.asarray(total) == 0.0) and np.all(
        np.asarray(sum(comps.values())) < 0
    )  # only penalties left


def test_bad_weights_and_spec_are_refused():
    with pytest.raises(ValueError, match="finite"):
        RewardWeights(orientation=float("nan"))
    with pytest.raises(ValueError, match="at least one term"):
        reward_source(GaitSpec(), RewardWeights(**{n: 0.0 for n in TERM_NAMES}))
    with pytest.raises(TypeError, match="GaitSpec"):
        reward_source("trot")


def test_desired_contact_follows_the_gait_clock():
    # phase_contact_target > 0.5 exactly where contacts_from_spec says stance (same convention),
    # except within the smoothing width of each edge.
    for gait in GAIT_NAMES:
        spec = GaitSpec.for_gait(gait)
        ideal = contacts_from_spec(spec, 2.0, 0.005)
        clock = np.mod(np.arange(ideal.shape[0]) * 0.005 * spec.stride_hz, 1.0)
        desired = np.asarray(phase_contact_target(jnp.asarray(clock), spec.offsets, spec.duty))
        agree = (desired > 0.5) == ideal
        assert agree.mean() > 0.97, (gait, agree.mean())
        assert desired.min() >= 0.0 and desired.max() <= 1.0 + 1e-6
        height = np.asarray(swing_height_target(jnp.asarray(clock), spec.offsets, spec.duty, 0.08))
        assert np.max(height[ideal]) < 2e-3 and np.isclose(height.max(), 0.08, atol=1e-3)


def _states_with_contacts(contacts, spec):
    """Standing states whose contacts/forces follow a given pattern, on the spec's clock."""
    t = contacts.shape[0]
    s = standing_reward_state(t)
    clock = np.mod(np.arange(t) * DT * spec.stride_hz, 1.0)
    force = np.where(contacts, 60.0, 0.0).astype(np.float32)
    return s.replace(
        foot_contact=jnp.asarray(contacts),
        foot_force=jnp.asarray(force),
        gait_phase=jnp.asarray(clock, jnp.float32),
    )


@pytest.mark.parametrize("gait", ["trot", "pace", "bound", "pronk"])
def test_gait_terms_prefer_their_own_contact_pattern(gait_fns, gait):
    spec = GaitSpec.for_gait(gait)
    fn = gait_fns[gait]
    own = _states_with_contacts(contacts_from_spec(spec, N * DT, DT), spec)
    scores = {}
    for other in ("trot", "pace", "bound", "pronk"):
        pattern = contacts_from_spec(
            GaitSpec.for_gait(other, stride_hz=spec.stride_hz, duty=spec.duty), N * DT, DT
        )
        _, comps = fn(
            own.replace(
                foot_contact=jnp.asarray(pattern),
                foot_force=jnp.asarray(np.where(pattern, 60.0, 0.0), jnp.float32),
            )
        )
        scores[other] = float(jnp.mean(comps["gait_contact"] + comps["gait_swing_force"]))
    assert max(scores, key=scores.get) == gait, scores


def test_flight_gaits_get_flight_weights():
    from maroesl_jax.rewards.templates import clock_aerial_fraction, default_weights

    pronk = GaitSpec.for_gait("pronk")
    assert abs(clock_aerial_fraction(pronk) - (1.0 - pronk.duty)) < 0.01
    assert clock_aerial_fraction(GaitSpec.for_gait("trot")) == 0.0
    for gait in ("trot", "pace", "bound", "walk"):
        assert default_weights(GaitSpec.for_gait(gait)) == DEFAULT_WEIGHTS
    w = default_weights(pronk)
    assert w.lin_vel_z == 0.0 and w.gait_contact > DEFAULT_WEIGHTS.gait_contact
    src = reward_source(pronk)
    assert "'lin_vel_z'" not in src and src == reward_source(pronk, w)


def test_the_templates_of_gaits_without_flight_are_one_program(gait_fns):
    """A second skill loads the first one's PPO and relabel programs from the compilation cache
    only if its rewards trace alike: the templates differ in numbers alone, which are inputs
    (rewards.constants). A flight gait drops a term (FLIGHT_CHANGES), so it is a program of its own."""
    from maroesl_jax.rewards.relabel import stack_rewards
    from maroesl_jax.rewards.templates import FLIGHT_AERIAL_MIN, clock_aerial_fraction

    s = random_reward_state(jax.random.PRNGKey(0), N)

    def program(gait: str, spec: GaitSpec) -> str:
        stacked = stack_rewards([compile_reward(reward_source(spec))] * 2)
        table = stacked.constant_table()
        return str(jax.make_jaxpr(lambda t, x: stacked(1, x, t))(table, s))

    walking = [g for g in GAIT_NAMES if clock_aerial_fraction(GaitSpec.for_gait(g)) < FLIGHT_AERIAL_MIN]
    assert {"trot", "pace", "bound"} <= set(walking)
    texts = {g: program(g, GaitSpec.for_gait(g)) for g in GAIT_NAMES}
    # Other numbers from another video (stride, speed, height, clearance) change no program either.
    video = GaitSpec.for_gait(
        "pace", stride_hz=1.7, forward_speed=0.31, base_height=0.29, foot_clearance=0.06
    )
    assert program("pace", video) == texts["trot"]
    assert all(texts[g] == texts["trot"] for g in walking), [g for g in walking if texts[g] != texts["trot"]]
    assert texts["pronk"] != texts["trot"]


def test_a_build_is_run_only_by_rewards_that_differ_from_its_own_in_numbers():
    """ppo.reward_signature, which decides whether a PPO stage may run the program built ahead
    for the template (pipeline.precompile.with_built)."""
    from maroesl_jax.ppo import reward_signature

    def sig(spec: GaitSpec, weights=None, k: int = 3) -> str:
        return reward_signature([compile_reward(reward_source(spec, weights))] * k)

    trot = sig(GaitSpec.for_gait("trot"))
    assert sig(GaitSpec.for_gait("pace", stride_hz=1.9, forward_speed=0.4)) == trot
    assert sig(GaitSpec.for_gait("trot"), DEFAULT_WEIGHTS.replace(feet_slip=0.0)) != trot  # a term dropped
    assert sig(GaitSpec.for_gait("trot"), k=2) != trot
    assert sig(GaitSpec.for_gait("pronk")) != trot  # flight: no vertical-velocity term
