"""The pronk template with a speed-tracking sigma scaled to the 0.3 m/s command.

Variant for benchmarks/ppo_gait.py (label pronk_tight), measured from scratch on an H200 beside the
plain pronk (benchmarks/RESULTS.md): 0.29 m/s for 0.3 where the template's exp(-err^2 / 0.25) ran
0.24. The built-in template now scales the velocity sigma the same way, from the command at each
step (templates.lin_tracking_sigma), so under the pronk's 0.3 m/s command this file computes what
`reward_source(GaitSpec.for_gait("pronk"))` does (tests/test_reference_rewards.py); it stays as
the source of that measurement.
Here the velocity sigma is 0.25 * (0.3 / 0.6)^2 = 0.0625, so the tracking term keeps 92.5 % at
0.23 m/s and 24 % standing still.
"""
# Task: the env runs the gait clock s.gait_phase at s.gait_hz and sets the command s.command;
# both come from the same gait spec, whose stride frequency and speed are listed for the reader.
GAIT = 'pronk'
STRIDE_HZ = 2.0
FORWARD_SPEED = 0.3  # m/s
GAIT_OFFSETS = (0.0, 0.0, 0.0, 0.0)  # phase offsets of FL, FR, RL, RR in cycles
DUTY = 0.45  # stance fraction of each foot's cycle
TARGET_HEIGHT = 0.27  # m
CLEARANCE = 0.08  # peak swing-foot height, m
TRACKING_SIGMA = 0.25
LIN_TRACKING_SIGMA = 0.0625  # (m/s)^2, for the forward/lateral velocity only
FORCE_SIGMA = 100.0  # N^2
FOOT_VEL_SIGMA = 1.0  # (m/s)^2
SOFT_LIMIT = 0.95
# Per-second scale of each term; component = dt * scale * term, total = sum of components.
SCALES = {
    'tracking_lin_vel': 1.0,
    'tracking_ang_vel': 0.5,
    'gait_contact': 2.5,
    'gait_swing_force': -2.0,
    'gait_stance_vel': -1.0,
    'feet_clearance': -20.0,
    'feet_slip': -0.1,
    'base_height': -2.0,
    'orientation': -5.0,
    'ang_vel_xy': -0.05,
    'action_rate': -0.01,
    'torques': -0.0002,
    'joint_limits': -1.0,
}


def compute_reward(s):
    desired = phase_contact_target(s.gait_phase, GAIT_OFFSETS, DUTY)  # [N, 4], 1 = stance
    contact = s.foot_contact.astype(jnp.float32)  # [N, 4]
    swing_height = swing_height_target(s.gait_phase, GAIT_OFFSETS, DUTY, CLEARANCE)  # [N, 4]
    joint_mid = 0.5 * (s.joint_lower + s.joint_upper)
    joint_half_range = 0.5 * SOFT_LIMIT * (s.joint_upper - s.joint_lower)
    terms = {}
    # follow the commanded forward/lateral velocity (body frame)
    terms['tracking_lin_vel'] = exp_kernel(jnp.sum(jnp.square(s.command[:, :2] - s.base_lin_vel[:, :2]), axis=-1), LIN_TRACKING_SIGMA)
    # follow the commanded yaw rate
    terms['tracking_ang_vel'] = exp_kernel(jnp.square(s.command[:, 2] - s.base_ang_vel[:, 2]), TRACKING_SIGMA)
    # feet in contact exactly when the gait clock says stance
    terms['gait_contact'] = jnp.mean(desired * contact + (1.0 - desired) * (1.0 - contact), axis=-1)
    # no ground force on feet that should swing
    terms['gait_swing_force'] = jnp.mean((1.0 - desired) * (1.0 - jnp.exp(-jnp.square(s.foot_force) / FORCE_SIGMA)), axis=-1)
    # no foot motion while a foot should be planted
    terms['gait_stance_vel'] = jnp.mean(desired * (1.0 - jnp.exp(-jnp.sum(jnp.square(s.foot_vel), axis=-1) / FOOT_VEL_SIGMA)), axis=-1)
    # lift swing feet along an arch up to CLEARANCE
    terms['feet_clearance'] = jnp.sum((1.0 - desired) * jnp.square(s.foot_height - swing_height), axis=-1)
    # planted feet do not slide
    terms['feet_slip'] = jnp.sum(contact * jnp.sum(jnp.square(s.foot_vel[:, :, :2]), axis=-1), axis=-1)
    # keep the trunk at TARGET_HEIGHT
    terms['base_height'] = jnp.square(s.base_height - TARGET_HEIGHT)
    # keep the trunk level
    terms['orientation'] = jnp.sum(jnp.square(s.projected_gravity[:, :2]), axis=-1)
    # no roll/pitch rates
    terms['ang_vel_xy'] = jnp.sum(jnp.square(s.base_ang_vel[:, :2]), axis=-1)
    # smooth actions
    terms['action_rate'] = jnp.sum(jnp.square(s.action - s.last_action), axis=-1)
    # low torques
    terms['torques'] = jnp.linalg.norm(s.torque, axis=-1) + jnp.sum(jnp.abs(s.torque), axis=-1)
    # stay inside 95% of the joint ranges
    terms['joint_limits'] = jnp.sum(jnp.maximum(jnp.abs(s.joint_pos - joint_mid) - joint_half_range, 0.0), axis=-1)
    components = {name: s.dt * SCALES[name] * value for name, value in terms.items()}
    total = sum(components.values())
    return total, components
