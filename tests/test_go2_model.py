import mujoco
import numpy as np
import pytest

from maroesl_jax.env import constants as c
from maroesl_jax.env.go2_model import load_mj_model, total_robot_mass


@pytest.mark.parametrize("collision", ["feet", "full"])
def test_model_matches_facts(collision):
    m = load_mj_model(collision)
    d = mujoco.MjData(m)
    assert total_robot_mass(m) == pytest.approx(15.206, abs=1e-3)
    assert m.nq == 19 and m.nv == 18 and m.nu == 12
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(1, m.njnt)]
    assert tuple(names) == c.JOINT_NAMES
    for leg in c.LEGS:
        assert m.body(f"{leg}_calf").pos[2] == pytest.approx(-0.213)  # thigh length
        foot = m.geom(f"{leg}_foot")
        assert foot.size[0] == pytest.approx(0.022)
        assert foot.pos[2] == pytest.approx(-0.213)  # calf length
        hip, thigh, calf = (m.joint(f"{leg}_{j}_joint").range for j in c.JOINTS_PER_LEG)
        np.testing.assert_allclose(hip, c.HIP_RANGE)
        np.testing.assert_allclose(thigh, c.FRONT_THIGH_RANGE if leg[0] == "F" else c.REAR_THIGH_RANGE)
        np.testing.assert_allclose(calf, c.CALF_RANGE)
    np.testing.assert_allclose(m.dof_damping[6:], 2.0)
    np.testing.assert_allclose(m.dof_armature[6:], 0.01)
    # Home-pose foot position relative to the base, from the facts sheet.
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    rel = d.site("FL_foot_site").xpos - d.body("base").xpos
    np.testing.assert_allclose(rel, [0.19216, 0.142, -0.26637], atol=2e-4)


def test_collision_variants():
    feet, full = load_mj_model("feet"), load_mj_model("full")

    def colliders(m):
        return {
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i)
            for i in range(m.ngeom)
            if m.geom_conaffinity[i] and i != 0
        }

    assert colliders(feet) == set(c.FOOT_GEOMS)
    full_set = colliders(full)
    assert set(c.FOOT_GEOMS) < full_set
    assert {"base_col", "FL_thigh_col", "RR_calf_lower_col", "FR_hip_col"} <= full_set
    # Each leg has a distinct colour on its visual geoms.
    colours = {tuple(full.geom_rgba[full.geom(f"{leg}_foot").id]) for leg in c.LEGS}
    assert len(colours) == 4
