"""The fast-path trial runner: resetting vs alignment condition (Remark 11, (2.40)), the stop rule, bad input,
and the human-limb environment's force seen by the handle's F/T sensor."""
import math
import mujoco
import numpy as np
import pytest

from control.interface import Obs

from experiments.fastpath import run_trials

from sim.arm_plant import ArmSim

from sim.environments import FreeMotion, HumanLimb


class Push:
    """A constant joint torque: the arm drifts, so the end of one trial differs from the start."""
    name = "push"
    velocity_gain = 0.0

    def __init__(self, tau):
        self.tau = np.asarray(tau, float)
        self.starts = []

    def start_trial(self, k, n, dt):
        self.first = True

    def step(self, obs):
        if self.first:
            self.starts.append(obs.q.copy())
            self.first = False
        return self.tau

    def end_trial(self):
        pass


def test_reset_condition_starts_every_trial_at_q0():
    sim = ArmSim("planar2_ch2")
    law = Push([0.01, 0.0])
    trials = run_trials(sim, law, FreeMotion(2), 0.2, 3, condition="reset")
    for q in law.starts:
        np.testing.assert_allclose(q, sim.q_init)
    assert np.abs(trials[-1].q[-1] - sim.q_init).max() > 1e-3


def test_alignment_condition_starts_where_the_last_trial_stopped():
    sim = ArmSim("planar2_ch2")
    law = Push([0.01, 0.0])
    trials = run_trials(sim, law, FreeMotion(2), 0.2, 3, condition="align")
    for k in (1, 2):
        end_prev = trials[k - 1].q[-1] + trials[k - 1].v[-1] * sim.dt  # the state after the last step
        np.testing.assert_allclose(law.starts[k], end_prev, atol=1e-5)
        np.testing.assert_allclose(trials[k].v[0], trials[k - 1].v[-1] + trials[k - 1].a[-1] * sim.dt, atol=1e-9)


def test_stop_rule_ends_the_run_early():
    sim = ArmSim("planar2_ch2")
    trials = run_trials(sim, Push([0.0, 0.0]), FreeMotion(2), 0.05, 10, stop=lambda t: t.k == 2)
    assert [t.k for t in trials] == [1, 2]


@pytest.mark.parametrize("kwargs, match", [({"condition": "rewind"}, "reset' or 'align"),
                                           ({"trials": 0}, "trials >= 1")])
def test_bad_runner_input(kwargs, match):
    sim = ArmSim("planar2_ch2")
    args = dict(duration=0.1, trials=1) | kwargs
    with pytest.raises(ValueError, match=match):
        run_trials(sim, Push([0, 0]), FreeMotion(2), **args)


def test_human_force_reaches_the_handle_sensor():
    """The limb's force enters through xfrc_applied at the handle, so the F/T sensor there measures it."""
    sim = ArmSim("planar2_ch6")
    limb = HumanLimb(lambda t: np.array([0.25, 0.0]), 1.0, 50.0, 0.0, 0.0, (0,))
    sim.prepare()
    x, xd = sim.ee()
    f = limb.force(0.0, sim.q, sim.v, sim.qacc, x, xd)
    np.testing.assert_allclose(f, [50 * (0.2 - 0.25), 0.0], atol=1e-9)
    sim.step(np.zeros(2), f_env=-f)
    adr = sim.model.sensor("ft_force").adr[0]
    # the sensor reads, in the site frame, what link 2 exerts on the massless handle: it balances the push -f
    mujoco.mj_forward(sim.model, sim.data)
    world = sim.data.site_xmat[sim.model.site("ee").id].reshape(3, 3) @ sim.data.sensordata[adr:adr + 3]
    np.testing.assert_allclose(world[:2], f, atol=1e-9)


def test_rest_trajectory_is_sampled_on_the_plant_grid():
    from experiments import cases as arm_cases
    from control import model as cm
    sim, rm = ArmSim("planar2_ch2"), cm.load("planar2_ch2")
    ref = arm_cases.rest_trajectory(arm_cases.get("ch2-free"), rm, 0.3, sim.dt)
    dt = sim.dt
    np.testing.assert_allclose(np.diff(ref.q, axis=0), dt * ref.dq[1:], atol=1e-15)  # q_{i+1} = q_i + dt q'_{i+1}
    np.testing.assert_allclose(np.diff(ref.dq, axis=0), dt * ref.ddq[:-1], atol=1e-12)
    # an arm driven by the inverse dynamics of that grid follows it: e, e' stay at round-off
    d = rm.data()
    sim.reset()
    for i in range(299):
        sim.prepare()
        tau = cm.mass_matrix(rm, d, sim.q) @ ref.ddq[i] + cm.coriolis(rm, d, sim.q, sim.v) @ sim.v + cm.gravity(rm, d, sim.q)
        sim.step(tau)
    assert np.abs(sim.q - ref.q[299]).max() < 1e-6 and np.abs(sim.v - ref.dq[299]).max() < 1e-4


def test_capped_learning_rate_keeps_the_sampled_law_finite():
    """Law 1 with S^-1 = 20 (S_0^-1 of (2.67)) and K = 5: as printed it diverges at 1 kHz; capped at half the
    sampled-data bound it learns."""
    from experiments import cases as arm_cases
    from control import learning as L, model as cm
    sim, rm = ArmSim("planar2_ch2"), cm.load("planar2_ch2")
    ref = arm_cases.rest_trajectory(arm_cases.get("ch2-free"), rm, 0.4, sim.dt)
    capped = L.LearningImpedanceRegressor(rm, ref, k_fb=5.0, s_inv=20.0, m_min=L.min_inertia(rm), mu=0.5)
    tr = run_trials(sim, capped, FreeMotion(2), 0.4, 6)
    z = [np.sqrt(np.mean(np.array(t.logs["z_bar"]) ** 2)) for t in tr]
    assert z[-1] < 0.5 * z[0]
    raw = L.LearningImpedanceRegressor(rm, ref, k_fb=5.0, s_inv=20.0)
    with pytest.raises(FloatingPointError, match=r"learning_regressor: the plant's simulation went unstable .* at trial [2-6]"):
        run_trials(sim, raw, FreeMotion(2), 0.4, 6)   # as printed it diverges: MuJoCo flags the step, the run stops


def test_impedance_learning_learns_from_its_impedance_model_not_the_inner_loop_error():
    """(4.25) with (4.15)'s e_x from (4.1)'s own trajectory q_d: the same forces teach the same C_x, G_x whatever
    the inner loop's tracking error; with no force and q_d on q_0 nothing is learned; a force raises or lowers the
    impedance as C(t) weighs tracking against force (cases 1 and 2 of §4.3)."""
    from control import model as cm
    from control.impedance_learning import ImpedanceLearning
    rm = cm.load("planar2_ch3")
    n, dt = 400, 1e-3
    t = np.arange(n) * dt
    q0 = np.stack([0.1 * t ** 2, -0.05 * t ** 2], 1)
    dq0, ddq0 = np.gradient(q0, dt, axis=0), np.tile([0.2, -0.1], (n, 1))

    def learn(cost, force, lag):
        law = ImpedanceLearning(rm, q0, dq0, ddq0, cost=cost, c_init=1.0, g_init=1.0, k_p=(20, 20), k_d=(1, 1),
                                s_1=(0.2, 0.2))
        law.start_trial(1, n, dt)
        for i in range(n):
            f = np.full(2, force * math.sin(math.pi * t[i] / t[-1]))
            law.step(Obs(i, t[i], q0[i] - lag, dq0[i], np.zeros(2), np.zeros(2), f))
        return law.data.C.copy(), law.data.G.copy()

    c_a, g_a = learn((50.0, 0.0, 1.0), 0.5, 0.0)
    c_b, g_b = learn((50.0, 0.0, 1.0), 0.5, 0.03)
    np.testing.assert_allclose(c_a, c_b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g_a, g_b, rtol=0, atol=1e-12)
    c_0, g_0 = learn((50.0, 0.0, 1.0), 0.0, 0.03)
    assert np.abs(c_0 - 1.0).max() < 1e-4 and np.abs(g_0 - 1.0).max() < 1e-4   # q_d's own discretisation only
    assert c_a.mean() > 1.0 and g_a.mean() > 1.0            # tracking weighted: stiffen
    c_2, g_2 = learn((0.1, 0.0, 1.0), 0.5, 0.0)
    assert c_2.mean() < 1.0 and g_2.mean() < 1.0            # force weighted: comply


def test_puma_coulomb_friction_holds_below_breakaway_and_slides_above():
    """Corke's Coulomb friction of joint 1 (docs/reference/control.md §3.1) on the fast path: under gravity compensation plus a
    joint-1 torque of half its breakaway the joint creeps inside the smoothing band without chattering (its
    velocity never changes sign); at 1.5 x breakaway it accelerates at (1.5 - 1) Tc / M_11 less its viscous friction."""
    from control import model as cm
    from plants.arms import puma_joint_friction
    _, visc, tc_pos, _ = puma_joint_friction()
    rm = cm.load("puma560")
    d = rm.data()
    for factor in (0.5, 1.5):
        sim = ArmSim("puma560")
        vs = []
        for _ in range(300):
            sim.prepare()
            tau = cm.gravity(rm, d, sim.q)
            tau[0] += factor * tc_pos[0]
            sim.step(tau)
            vs.append(sim.v[0])
        vs = np.array(vs)
        if factor < 1:
            assert np.abs(vs).max() < 2 * ArmSim.COULOMB_WIDTH
            assert np.all(vs[5:] >= 0)            # creeps one way: no chattering across q' = 0
        else:
            m11 = cm.mass_matrix(rm, d, sim.q)[0, 0]
            accel = (vs[60] - vs[20]) / (40 * sim.dt)
            expected = (0.5 * tc_pos[0] - visc[0] * 0.5 * (vs[60] + vs[20])) / m11
            assert accel == pytest.approx(expected, rel=0.05), (accel, expected)


class NaNAfter(Push):
    """A constant torque that turns NaN at sample `at`."""
    def __init__(self, tau, at):
        super().__init__(tau)
        self.at = at

    def step(self, obs):
        return np.full_like(self.tau, np.nan) if obs.i >= self.at else self.tau


@pytest.mark.parametrize("plant,delay", [("planar2_ch2", 0), ("planar2_ch2", 2), ("puma560", 0)])
def test_a_non_finite_torque_stops_the_run_at_the_sample_it_reaches_the_plant(plant, delay):
    """MuJoCo's bad-control flag is the per-sample check: the error names the torque and the instant it is applied
    (`delay` samples after the law gave it), not a diverged simulation."""
    sim = ArmSim(plant)
    law = NaNAfter(np.zeros(sim.nv), at=120)
    env = FreeMotion(sim.nv)
    with pytest.raises(FloatingPointError, match=rf"push: non-finite torque at trial 1, t = 0\.{120 + delay:03d} s"):
        run_trials(sim, law, env, 0.3, 1, delay=delay)
    assert run_trials(sim, NaNAfter(np.zeros(sim.nv), at=10 ** 6), env, 0.3, 1)[0].tau.shape == (300, sim.nv)
