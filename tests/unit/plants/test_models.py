"""The plants: Pinocchio (controller side) and MuJoCo (simulator) agree on M, C q', G and J at random states,
the PUMA560 matches Corke's published gravity load, the regressor reproduces the dynamics, and the shipped
MJCF files are what plants/ generates."""
import mujoco
import numpy as np
import pytest

from control import model as cm
import plants
from plants.arms import PLANAR_ARMS, ArmVariation

PLANTS = sorted(plants.plants())


def _rel(a, b):
    return float(np.abs(a - b).max() / max(1.0, float(np.abs(b).max())))


VARIED = ArmVariation(mass=1.5, length=1.2, damping=0.05)


@pytest.mark.parametrize("name,var", [(n, None) for n in PLANTS] + [("planar2_ch3", VARIED), ("puma560", VARIED)])
def test_pinocchio_agrees_with_mujoco(name, var):
    path = plants.mjcf_path(name) if var is None else plants.model_path(name, var)
    mm = mujoco.MjModel.from_xml_path(str(path))
    md = mujoco.MjData(mm)
    rm = cm.load(name, path)
    d = rm.data()
    site = mm.site(cm.EE_SITE.get(name, "ee")).id
    rng = np.random.default_rng(7)
    for _ in range(20):
        q, v = rng.uniform(-np.pi, np.pi, mm.nq), rng.uniform(-3, 3, mm.nv)
        md.qpos[:], md.qvel[:] = q, v
        mujoco.mj_forward(mm, md)
        m_mj = np.zeros((mm.nv, mm.nv))
        mujoco.mj_fullM(mm, md, m_mj)
        assert _rel(cm.mass_matrix(rm, d, q), m_mj) < 1e-9
        md.qvel[:] = 0
        mujoco.mj_forward(mm, md)
        g_mj = md.qfrc_bias.copy()
        assert _rel(cm.gravity(rm, d, q), g_mj) < 1e-9
        md.qvel[:] = v
        mujoco.mj_forward(mm, md)
        cv_mj = md.qfrc_bias - g_mj
        assert _rel(cm.coriolis(rm, d, q, v) @ v, cv_mj) < 1e-9
        jp, jr = np.zeros((3, mm.nv)), np.zeros((3, mm.nv))
        mujoco.mj_jacSite(mm, md, jp, jr, site)
        assert _rel(cm.jacobian_full(rm, d, q), np.vstack([jp, jr])) < 1e-9


def test_puma560_gravity_load_matches_corke():
    """RTB's gravload(qn) = [0, 31.6399, 6.0351, 0, 0.0283, 0] (docs/reference/control.md §3.2)."""
    rm = cm.load("puma560")
    g = cm.gravity(rm, rm.data(), [0, np.pi / 4, np.pi, 0, np.pi / 4, 0])
    np.testing.assert_allclose(g, [0, 31.6399, 6.0351, 0, 0.0283, 0], atol=1e-4)


@pytest.mark.parametrize("name", ["planar2_ch2", "puma560"])
def test_slotine_li_regressor_reproduces_dynamics(name):
    rm = cm.load(name)
    d = rm.data()
    theta = cm.true_parameters(rm)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, v, v_r, a_r = (rng.uniform(-2, 2, rm.nv) for _ in range(4))
        ref = cm.mass_matrix(rm, d, q) @ a_r + cm.coriolis(rm, d, q, v) @ v_r + cm.gravity(rm, d, q)
        assert _rel(cm.slotine_li_regressor(rm, d, q, v, v_r, a_r) @ theta, ref) < 1e-9
        work = np.full((rm.nv, rm.n_params), np.nan)   # a law's workspace holds the last sample's Y, or anything
        assert np.array_equal(cm.slotine_li_regressor(rm, d, q, v, v_r, a_r, out=work),
                              cm.slotine_li_regressor(rm, d, q, v, v_r, a_r))


@pytest.mark.parametrize("name", ["planar2_ch6", "puma560"])
def test_one_kinematics_pass_gives_the_pose_and_the_jacobian_of_their_own_functions(name):
    rm = cm.load(name)
    d = rm.data()
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.uniform(-2, 2, rm.nv)
        x, R, J = cm.ee_kinematics(rm, d, q)
        x_ref, R_ref = cm.ee_pose(rm, rm.data(), q)
        assert np.array_equal(x, x_ref) and np.array_equal(R, R_ref)
        assert np.array_equal(J, cm.jacobian(rm, rm.data(), q))


def test_the_closed_form_2x2_solve_agrees_with_lapack_and_refuses_a_singular_matrix():
    rng = np.random.default_rng(5)
    for _ in range(200):
        A, b = rng.uniform(-1, 1, (2, 2)), rng.uniform(-1, 1, 2)
        if np.linalg.cond(A) > 1e6:
            continue
        ref = np.linalg.solve(A, b)
        assert np.abs(cm.solve(A, b) - ref).max() <= 1e-12 * np.linalg.cond(A) * np.abs(ref).max()
    A3 = rng.uniform(-1, 1, (3, 3))
    assert np.array_equal(cm.solve(A3, np.ones(3)), np.linalg.solve(A3, np.ones(3)))   # any other size: LAPACK's
    with pytest.raises(np.linalg.LinAlgError):
        cm.solve(np.array([[1.0, 2.0], [2.0, 4.0]]), np.ones(2))


def test_planar_arm_mass_matrix_is_the_thesis_formula():
    """(2.63): M11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 c2) + i1 + i2, M12 = m2 (lc2^2 + l1 lc2 c2) + i2,
    M22 = m2 lc2^2 + i2, and G = 0 in the horizontal plane."""
    p = PLANAR_ARMS["planar2_ch2"]
    rm = cm.load("planar2_ch2")
    q = np.array([0.3, 1.1])
    c2 = np.cos(q[1])
    m11 = p.m * p.l_c ** 2 + p.m * (p.l ** 2 + p.l_c ** 2 + 2 * p.l * p.l_c * c2) + 2 * p.i
    m12 = p.m * (p.l_c ** 2 + p.l * p.l_c * c2) + p.i
    m22 = p.m * p.l_c ** 2 + p.i
    np.testing.assert_allclose(cm.mass_matrix(rm, rm.data(), q), [[m11, m12], [m12, m22]], rtol=1e-12)
    np.testing.assert_allclose(cm.gravity(rm, rm.data(), q), 0, atol=1e-12)


@pytest.mark.parametrize("name", ["planar2_ch2", "puma560"])
def test_a_varied_arm_scales_as_its_factors_say(name):
    """Every mass x s_m and every length x s_l: the links' part of M(q) x s_m s_l^2 (the PUMA's motor armature
    stays), G(q) x s_m s_l, the end-effector's position x s_l; the damping lands on every joint; MuJoCo and Pinocchio
    read the one file."""
    s_m, s_l = 1.7, 0.8
    var = ArmVariation(mass=s_m, length=s_l, damping=0.03)
    nominal, varied = cm.load(name), cm.load(name, plants.model_path(name, var))
    armature = np.diag(np.asarray(nominal.pin_model.armature, float))
    q = np.random.default_rng(2).uniform(-1.5, 1.5, nominal.nv)
    m_nom = cm.mass_matrix(nominal, nominal.data(), q) - armature
    m_var = cm.mass_matrix(varied, varied.data(), q) - armature
    assert _rel(m_var, s_m * s_l ** 2 * m_nom) < 1e-7      # 9 printed digits, link 3 kept off its edge
    assert _rel(cm.gravity(varied, varied.data(), q), s_m * s_l * cm.gravity(nominal, nominal.data(), q)) < 1e-9
    np.testing.assert_allclose(cm.ee_position(varied, varied.data(), q), s_l * cm.ee_position(nominal, nominal.data(), q),
                               atol=1e-12)
    mm = mujoco.MjModel.from_xml_path(str(plants.model_path(name, var)))
    base = mujoco.MjModel.from_xml_path(str(plants.mjcf_path(name)))
    np.testing.assert_allclose(mm.dof_damping - base.dof_damping, 0.03, atol=1e-12)
    assert plants.model_path(name, var) == plants.model_path(name, ArmVariation(s_m, s_l, 0.03))   # generated once
    assert plants.model_path(name, ArmVariation()) == plants.mjcf_path(name)


def test_a_variation_out_of_range_or_of_the_wrist_is_refused():
    with pytest.raises(ValueError, match="mass and length factors > 0"):
        ArmVariation(mass=0.0)
    with pytest.raises(ValueError, match="damping >= 0"):
        ArmVariation(damping=-0.1)
    with pytest.raises(ValueError, match="cannot be varied"):
        plants.model_path("wrist", ArmVariation(mass=2.0))


def test_shipped_models_match_generator():
    for name, text in plants.plants().items():
        assert plants.mjcf_path(name).read_text() == text, f"plants/models/{name}.xml is stale: run python -m plants"


def test_unknown_plant_is_a_clear_error():
    with pytest.raises(FileNotFoundError, match="known plants"):
        plants.mjcf_path("puma600")


def _pinocchio_only(rm: cm.RobotModel) -> cm.RobotModel:
    """The same model with its closed forms off: every function goes through Pinocchio (the oracle)."""
    import copy
    ref = copy.copy(rm)
    object.__setattr__(ref, "planar", None)
    return ref


def _skewed_planar(name: str) -> cm.RobotModel:
    """A planar arm placed off the origin and turned about z at every joint and at the end effector, gravity in
    the plane and rotor armature: every constant of the closed forms away from the shipped arms' zeros."""
    import pinocchio as pin
    rm = cm.load(name, gravity=(3.0, -8.0, -2.0))
    m = rm.pin_model.copy()
    turn = lambda a: pin.utils.rpyToMatrix(0.0, 0.0, a)
    m.jointPlacements[1] = pin.SE3(turn(0.4), np.array([0.05, -0.1, 0.3]))
    m.jointPlacements[2] = pin.SE3(turn(-0.7), np.array([0.2, 0.03, 0.0]))
    f = m.frames[rm.ee_frame]
    f.placement = pin.SE3(turn(1.1), np.array([0.15, -0.04, 0.0]))
    m.frames[rm.ee_frame] = f
    m.inertias[2] = pin.Inertia(1.3, np.array([0.08, 0.02, 0.01]), np.diag([0.01, 0.02, 0.03]))
    return cm.with_armature(cm.RobotModel(m, rm.ee_frame, rm.task_rows, name), [0.02, 0.05])


@pytest.mark.parametrize("make", [lambda: cm.load("planar2_ch6"), lambda: cm.load("planar2_ch2"),
                                  lambda: _skewed_planar("planar2_ch3")], ids=["ch6", "ch2", "skewed"])
def test_the_planar_closed_forms_agree_with_pinocchio_to_rounding(make):
    rm = make()
    assert rm.planar is not None
    ref = _pinocchio_only(rm)
    d, d_ref = rm.data(), ref.data()
    theta = cm.true_parameters(rm)
    rng = np.random.default_rng(11)
    worst_y, worst_k = 0.0, 0.0
    for _ in range(200):
        q, v, v_r, a_r = (rng.uniform(-3, 3, 2) for _ in range(4))
        y, y_ref = cm.slotine_li_regressor(rm, d, q, v, v_r, a_r), cm.slotine_li_regressor(ref, d_ref, q, v, v_r, a_r)
        worst_y = max(worst_y, _rel(y, y_ref))
        dyn = cm.mass_matrix(ref, d_ref, q) @ a_r + cm.coriolis(ref, d_ref, q, v) @ v_r + cm.gravity(ref, d_ref, q)
        assert _rel(y @ theta, dyn) < 1e-12
        for got, want in zip(cm.ee_kinematics(rm, d, q), cm.ee_kinematics(ref, d_ref, q)):
            assert got.shape == want.shape
            worst_k = max(worst_k, _rel(got, want))
        assert _rel(cm.jacobian(rm, d, q), cm.jacobian(ref, d_ref, q)) < 1e-12
        x_target = cm.ee_position(ref, d_ref, q) + rng.uniform(-0.02, 0.02, 2)
        step, step_ref = cm.ik_step(rm, d, q, x_target), cm.ik_step(ref, d_ref, q, x_target)
        worst_k = max(worst_k, _rel(step - q, step_ref - q))
    assert worst_y < 1e-12 and worst_k < 1e-12, (worst_y, worst_k)
    assert np.abs(y_ref).max() > 0.1   # the comparison is of values, not of zeros


def test_an_inverse_kinematics_step_converges_to_the_target_and_refuses_a_singular_jacobian():
    """Newton's step q + J^-1 (x* - phi(q)): quadratic convergence from 0.05 rad away, and the stretched arm
    (q_2 = 0, det J = 0) raises instead of returning a huge step."""
    for rm in (cm.load("planar2_ch6"), _pinocchio_only(cm.load("planar2_ch6"))):
        d = rm.data()
        q_star = np.array([0.3, 1.2])
        x_star = cm.ee_position(rm, d, q_star)
        q, errors = q_star + 0.05, []
        for _ in range(4):
            q = cm.ik_step(rm, d, q, x_star)
            errors.append(float(np.abs(cm.ee_position(rm, d, q) - x_star).max()))
        assert 1e-5 < errors[0] < 1e-2 and errors[1] < 10 * errors[0] ** 2 and errors[3] < 1e-14, errors
        np.testing.assert_allclose(q, q_star, atol=1e-12)
        with pytest.raises(np.linalg.LinAlgError):
            cm.ik_step(rm, d, np.array([0.3, 0.0]), x_star)


def test_only_a_planar_two_link_arm_gets_the_closed_forms():
    import pinocchio as pin
    assert cm.load("puma560").planar is None and cm.load("wrist").planar is None
    rm = cm.load("planar2_ch6")
    m = rm.pin_model.copy()
    m.jointPlacements[2] = pin.SE3(pin.utils.rpyToMatrix(0.1, 0.0, 0.0), np.array([0.2, 0.0, 0.0]))   # a tilted joint
    assert cm.RobotModel(m, rm.ee_frame, rm.task_rows, rm.name).planar is None
    m = rm.pin_model.copy()
    f = m.frames[rm.ee_frame]
    f.placement = pin.SE3(np.eye(3), np.array([0.2, 0.0, 0.05]))   # an end effector out of the plane
    m.frames[rm.ee_frame] = f
    assert cm.RobotModel(m, rm.ee_frame, rm.task_rows, rm.name).planar is None
