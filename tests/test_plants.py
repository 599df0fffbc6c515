"""Plants, trajectories and data collection (runtime/plant.py, runtime/trajectory.py, runtime/collect.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nirc.commands.data import run_data_command
from nirc.dataset import load_dataset
from nirc.errors import NircError
from nirc.plants import PLANT_NAMES
from runtime import collect, plant, trajectory

PLANTS = list(PLANT_NAMES)
JOINTS = {
    "icub": [
        "l_shoulder_pitch",
        "l_shoulder_roll",
        "l_shoulder_yaw",
        "l_elbow",
        "l_wrist_prosup",
        "l_wrist_pitch",
        "l_wrist_yaw",
    ],
    "baxter": ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"],
}


def random_states(p: plant.Plant, n: int, seed: int, margin: float = 0.05):
    """States strictly inside the joint limits (no limit constraint active)."""
    rng = np.random.default_rng(seed)
    span = p.q_upper - p.q_lower
    q = rng.uniform(p.q_lower + margin * span, p.q_upper - margin * span, size=(n, p.dof))
    qd = rng.normal(0.0, 1.0, size=(n, p.dof))
    qdd = rng.normal(0.0, 3.0, size=(n, p.dof))
    return q, qd, qdd


def reference_reduced_model(name: str):
    """The nominal model exactly as the acceptance check builds it."""
    import pinocchio as pin

    root = plant.robots_dir()
    urdf = root / plant.PLANTS[name].urdf
    m = pin.buildModelFromUrdf(str(urdf))
    keep = [m.getJointId(j) for j in JOINTS[name]]
    return pin.buildReducedModel(m, [i for i in range(1, m.njoints) if i not in keep], pin.neutral(m))


# --- plant construction -----------------------------------------------------------------------


@pytest.mark.parametrize("name", PLANTS)
def test_plant_api(name):
    p = plant.make_plant(name)
    assert p.name == name and p.dof == 7 and p.joint_names == JOINTS[name]
    for a in (p.q_lower, p.q_upper, p.effort_limit):
        assert a.shape == (7,) and a.dtype == np.float64
    assert np.all(p.q_upper > p.q_lower) and np.all(p.effort_limit > 0)
    m = p.mj_model
    assert m.nq == m.nv == m.nu == 7
    assert m.opt.timestep == pytest.approx(plant.SIM_DT)
    assert np.allclose(m.opt.gravity, [0, 0, -9.81])
    # torque actuators, gear 1, limited to the URDF efforts
    assert np.allclose(m.actuator_gear[:, 0], 1.0)
    assert np.allclose(m.actuator_ctrlrange[:, 1], p.effort_limit)
    assert np.allclose(m.actuator_ctrlrange[:, 0], -p.effort_limit)
    assert np.allclose(m.jnt_range, np.stack([p.q_lower, p.q_upper], 1))
    assert [m.joint(i).name for i in range(7)] == JOINTS[name]
    assert p.mass_matrix(p.mid_pose).shape == (7, 7)
    assert np.allclose(p.mass_matrix(p.mid_pose), p.mass_matrix(p.mid_pose).T)


@pytest.mark.parametrize("name", PLANTS)
def test_nominal_model_is_the_reference_reduction(name):
    """The plant's nominal RNEA is that of the check's own reduced-model construction."""
    import pinocchio as pin

    ref = reference_reduced_model(name)
    data = ref.createData()
    p = plant.make_plant(name)
    q, qd, qdd = random_states(p, 20, seed=1)
    for i in range(len(q)):
        assert np.array_equal(p.rnea(q[i], qd[i], qdd[i]), pin.rnea(ref, data, q[i], qd[i], qdd[i]))
    assert np.allclose(p.effort_limit, ref.effortLimit)


@pytest.mark.parametrize("name", PLANTS)
def test_nominal_profile_mujoco_inverse_equals_rnea(name):
    p = plant.make_plant(name, "nominal")
    q, qd, qdd = random_states(p, 200, seed=2)
    a = p.rnea(q, qd, qdd)
    b = p.inverse_dynamics_mujoco(q, qd, qdd)
    scale = np.abs(a).max(axis=1, keepdims=True)
    assert np.all(np.abs(a - b) <= 1e-6 * scale + 1e-9)
    # the joint-space inertia agrees too
    assert np.allclose(p.mass_matrix(q[0]), p.mass_matrix_mujoco(q[0]), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("name", PLANTS)
def test_default_profile_differs_by_damping_and_armature(name):
    """With friction loss switched off, MuJoCo − RNEA is exactly damping·q̇ + armature·q̈."""
    spec = plant.PLANTS[name]
    prof = dataclasses.replace(spec.profiles["default"], name="no-friction", frictionloss=(0.0,) * 7)
    p = plant.make_plant(name, prof)
    q, qd, qdd = random_states(p, 100, seed=3)
    diff = p.inverse_dynamics_mujoco(q, qd, qdd) - p.rnea(q, qd, qdd)
    expected = np.array(prof.damping) * qd + np.array(prof.armature) * qdd
    assert np.allclose(diff, expected, rtol=1e-6, atol=1e-8)
    assert np.abs(expected).max() > 1e-3  # the terms are really there


@pytest.mark.parametrize("name", PLANTS)
def test_default_profile_friction_is_bounded_and_opposes_motion(name):
    p = plant.make_plant(name, "default")
    prof = p.profile
    assert all(v > 0 for v in prof.damping) and all(v > 0 for v in prof.frictionloss)
    assert all(v > 0 for v in prof.armature) and all(v > 0 for v in prof.tau_noise_std)
    q, qd, qdd = random_states(p, 100, seed=4)
    qd = np.where(np.abs(qd) < 0.2, 0.2 * np.sign(qd + 1e-12), qd)  # clearly moving
    rest = p.inverse_dynamics_mujoco(q, qd, qdd) - p.rnea(q, qd, qdd)
    rest -= np.array(prof.damping) * qd + np.array(prof.armature) * qdd
    fl = np.array(prof.frictionloss)
    assert np.all(np.abs(rest) <= fl * (1 + 1e-6) + 1e-9)
    # the motor must supply friction in the direction of motion
    assert np.all(rest * np.sign(qd) >= -1e-9)
    assert np.abs(rest).max() > 0.5 * fl.min()


@pytest.mark.parametrize("name", PLANTS)
def test_payload_profile_adds_the_payload_rigid_body(name):
    """MuJoCo(payload) − MuJoCo(no payload) equals the RNEA of the payload as a rigid body."""
    import pinocchio as pin

    spec = plant.PLANTS[name]
    pay = spec.profiles["payload"]
    assert pay.payload_mass > 0
    base = dataclasses.replace(pay, name="nf", frictionloss=(0.0,) * 7, payload_mass=0.0)
    with_pay = dataclasses.replace(pay, name="nfp", frictionloss=(0.0,) * 7)
    p0, p1 = plant.make_plant(name, base), plant.make_plant(name, with_pay)
    q, qd, qdd = random_states(p0, 30, seed=5)
    d_mj = p1.inverse_dynamics_mujoco(q, qd, qdd) - p0.inverse_dynamics_mujoco(q, qd, qdd)
    # the same payload appended to the nominal model's last link
    pm = p0.pin_model.copy()
    frame = pm.frames[pm.getFrameId(spec.hand_frame)]
    i = 0.4 * pay.payload_mass * 0.03**2
    body = pin.Inertia(pay.payload_mass, np.array(frame.placement.translation), np.eye(3) * i)
    pm.inertias[7] = pm.inertias[7] + body
    dm = pm.createData()
    d_pin = np.array([pin.rnea(pm, dm, *s) for s in zip(q, qd, qdd, strict=True)]) - p0.rnea(q, qd, qdd)
    assert np.allclose(d_mj, d_pin, rtol=1e-6, atol=1e-8)
    assert np.abs(d_pin).max() > 1e-2


def test_unknown_plant_or_profile_lists_valid_ones():
    with pytest.raises(NircError, match="icub") as e:
        plant.make_plant("ur5")
    assert "baxter" in str(e.value)
    with pytest.raises(NircError, match="nominal") as e:
        plant.make_plant("icub", "heavy")
    assert "default" in str(e.value) and "payload" in str(e.value)
    assert plant.plant_names() == ["baxter", "icub"]
    assert plant.profile_names("icub") == ["nominal", "default", "payload"]


def test_bad_custom_profile_is_rejected():
    prof = dataclasses.replace(plant.PLANTS["icub"].profiles["default"], name="bad", damping=(-1.0,) * 7)
    with pytest.raises(NircError, match="damping"):
        plant.make_plant("icub", prof)


def test_robots_dir_holds_both_urdfs():
    root = plant.robots_dir()
    for spec in plant.PLANTS.values():
        assert (root / spec.urdf).is_file()


# --- simulator --------------------------------------------------------------------------------


def test_simulator_step_clips_and_counts_saturation():
    p = plant.make_plant("baxter")
    sim = p.simulator()
    applied = sim.step(10 * p.effort_limit)
    assert np.array_equal(applied, p.effort_limit)
    assert sim.saturations == 1
    assert sim.time == pytest.approx(plant.SIM_DT)


@pytest.mark.parametrize("name", PLANTS)
def test_servo_holds_the_arm_against_gravity(name):
    """Feedforward = the plant's own static torque plus the 1 kHz PD keeps the arm where it is."""
    p = plant.make_plant(name, "default")
    sim = p.simulator()
    q0 = p.mid_pose
    sim.reset(q0)
    kp, kd = p.pd_gains()
    assert np.all(kp > 0) and np.all(kd > 0)
    tau_ff = p.rnea(q0, np.zeros(7), np.zeros(7))
    ref = np.repeat(q0[None], plant.SUBSTEPS, 0)
    for _ in range(100):  # 1 s
        mean = sim.servo(tau_ff, ref, np.zeros_like(ref), kp, kd)
    assert np.all(np.abs(mean) <= p.effort_limit)
    assert np.abs(sim.q - q0).max() < 0.02
    assert np.abs(sim.qd).max() < 0.05


def numpy_servo(sim, tau_ff, q_ref, qd_ref, kp, kd):
    """The servo as numpy expressions (what runtime/servo_kernel.py compiles)."""
    import mujoco

    d, lim, acc = sim.data, sim.plant.effort_limit, np.zeros_like(tau_ff)
    for i in range(len(q_ref)):
        t = tau_ff + kp * (q_ref[i] - d.qpos) + kd * (qd_ref[i] - d.qvel)
        c = np.clip(t, -lim, lim)
        sim.saturations += bool((c != t).any())
        d.ctrl[:] = c
        mujoco.mj_step(sim.model, d)
        acc += c
    return acc / len(q_ref)


@pytest.mark.parametrize("name", PLANTS)
def test_servo_is_the_numpy_expression_bit_for_bit(name, tmp_path, monkeypatch):
    """The compiled PD step gives the very floats of the numpy expression: clipped and unclipped
    joints, saturation counts, and the state after many periods."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings (the NaN command below) to MUJOCO_LOG.TXT here
    p = plant.make_plant(name, "default")
    kp, kd = p.pd_gains()
    rng = np.random.default_rng(5)
    a, b = p.simulator(), p.simulator()
    for sim in (a, b):
        sim.reset(p.mid_pose)
    for k in range(40):
        tau_ff = p.gravity(a.q) + rng.normal(0, 0.3 if k % 4 else 3.0, p.dof) * p.effort_limit
        q_ref = p.mid_pose + rng.normal(0, 0.05, (plant.SUBSTEPS, p.dof))
        qd_ref = rng.normal(0, 0.2, (plant.SUBSTEPS, p.dof))
        got = a.servo(tau_ff, q_ref, qd_ref, kp, kd)
        expect = numpy_servo(b, tau_ff, q_ref, qd_ref, kp, kd)
        assert np.array_equal(got, expect)
        assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.qvel, b.data.qvel)
        assert a.saturations == b.saturations
    assert 0 < a.saturations < 40 * plant.SUBSTEPS  # both branches were taken
    # a non-finite feedforward is passed on and counted as clipped, as np.clip and c != t do
    bad = np.full(p.dof, np.nan)
    with np.errstate(invalid="ignore"):
        got, expect = (
            a.servo(bad, q_ref[:1], qd_ref[:1], kp, kd),
            numpy_servo(b, bad, q_ref[:1], qd_ref[:1], kp, kd),
        )
    assert np.isnan(got).all() and np.isnan(expect).all() and a.saturations == b.saturations


# --- trajectories -----------------------------------------------------------------------------


def test_min_jerk_segment_shape():
    tr = trajectory.ReachingTrajectory(waypoints=np.array([[0.0], [1.0]]), times=np.array([0.0, 2.0]))
    q, qd, qdd = tr.sample(np.array([-1.0, 0.0, 1.0, 2.0, 3.0]))
    assert np.allclose(q[:, 0], [0.0, 0.0, 0.5, 1.0, 1.0])
    assert np.allclose(qd[[0, 1, 3, 4], 0], 0.0) and np.allclose(qdd[[0, 1, 3, 4], 0], 0.0)
    assert qd[2, 0] == pytest.approx(trajectory.MINJERK_PEAK_SPEED / 2.0)  # peak at mid-segment
    q1, qd1, qdd1 = tr.sample(1.0)
    assert q1.shape == (1,) and q1[0] == pytest.approx(0.5)


def test_reaching_derivatives_are_consistent_and_seeded():
    lo, hi = -np.ones(3), np.ones(3)
    tr = trajectory.reaching_trajectory(lo, hi, 20.0, seed=3, segment_s=(0.5, 1.5), vmax=2.0)
    tr2 = trajectory.reaching_trajectory(lo, hi, 20.0, seed=3, segment_s=(0.5, 1.5), vmax=2.0)
    tr3 = trajectory.reaching_trajectory(lo, hi, 20.0, seed=4, segment_s=(0.5, 1.5), vmax=2.0)
    assert np.array_equal(tr.waypoints, tr2.waypoints) and np.array_equal(tr.times, tr2.times)
    assert not np.array_equal(tr.waypoints, tr3.waypoints)
    assert tr.duration >= 20.0 and np.all(np.diff(tr.times) >= 0.5)
    h = 1e-5
    t = np.linspace(0.01, 19.9, 997)
    q, qd, qdd = tr.sample(t)
    qp, qdp, _ = tr.sample(t + h)
    qm, qdm, _ = tr.sample(t - h)
    assert np.allclose((qp - qm) / (2 * h), qd, atol=1e-5)
    assert np.allclose((qdp - qdm) / (2 * h), qdd, atol=1e-4)
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    assert np.abs(tr.sample(np.linspace(0, tr.duration, 20001))[1]).max() <= 2.0 + 1e-9


def test_reaching_rejects_bad_inputs():
    with pytest.raises(NircError):
        trajectory.reaching_trajectory(np.ones(2), np.zeros(2), 1.0)
    with pytest.raises(NircError, match="segment"):
        trajectory.reaching_trajectory(np.zeros(2), np.ones(2), 1.0, segment_s=(0.0, 1.0))
    with pytest.raises(NircError, match="too tight"):
        trajectory.reaching_trajectory(np.zeros(2), np.ones(2), 1.0, accept=lambda pts: False, max_tries=10)


@pytest.mark.parametrize("name", PLANTS)
def test_plant_reaching_stays_in_box_and_respects_gravity_headroom(name):
    p = plant.make_plant(name)
    tr = trajectory.plant_reaching(p, 30.0, seed=0)
    lo, hi = trajectory.reach_box(p)
    assert np.all(lo > p.q_lower) and np.all(hi < p.q_upper)
    assert np.all(tr.waypoints >= lo) and np.all(tr.waypoints <= hi)
    q = tr.sample(np.linspace(0, tr.duration, 400))[0]
    g = np.abs(p.gravity(q))
    assert np.all(g <= p.spec.reach_gravity_fraction * p.effort_limit + 1e-9)


# --- data collection --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_runs():
    return {name: collect.collect_dataset(name, samples=300, seed=11, progress=False) for name in PLANTS}


@pytest.mark.parametrize("name", PLANTS)
def test_collection_is_physical(short_runs, name):
    ds = short_runs[name]
    p = plant.make_plant(name)
    assert ds.n == 300 and ds.dof == 7 and ds.dt == pytest.approx(0.01)
    for a in (ds.q, ds.qd, ds.qdd, ds.tau):
        assert a.shape == (300, 7) and np.isfinite(a).all()
    assert np.all(ds.q >= p.q_lower) and np.all(ds.q <= p.q_upper)
    assert np.all(np.abs(ds.tau) <= p.effort_limit)
    assert np.all(ds.q.max(0) - ds.q.min(0) > 0.1), "every joint moves"
    assert np.all(ds.episode == 0)
    m = ds.meta
    assert m["plant"] == name and m["joints"] == JOINTS[name] and m["profile"] == "default"
    assert m["seed"] == 11 and 0 < m["train_end"] < 300
    assert m["saturated_servo_steps"] == 0
    # q̈ is the forward difference of the logged velocity
    assert np.allclose(ds.qdd[:-1], (ds.qd[1:] - ds.qd[:-1]) / ds.dt)


@pytest.mark.parametrize("name", PLANTS)
def test_collection_is_deterministic_per_seed(short_runs, name):
    again = collect.collect_dataset(name, samples=300, seed=11, progress=False)
    other = collect.collect_dataset(name, samples=300, seed=12, progress=False)
    ds = short_runs[name]
    for k in ("q", "qd", "qdd", "tau", "episode"):
        assert np.array_equal(getattr(ds, k), getattr(again, k)), k
    assert not np.array_equal(ds.q, other.q)


def test_nominal_baxter_loop_is_explained_by_rnea():
    """Without unmodeled dynamics or noise, the logged torque is the nominal RNEA of the logged state."""
    ds = collect.collect_dataset("baxter", samples=400, seed=1, profile="nominal", progress=False)
    p = plant.make_plant("baxter", "nominal")
    err = ((p.rnea(ds.q, ds.qd, ds.qdd) - ds.tau) ** 2).mean(0) / ds.tau.var(0)
    assert err.mean() < 1e-3
    assert np.max(ds.meta["tracking_rmse_rad"]) < 0.01


@pytest.mark.parametrize("name", PLANTS)
def test_default_profile_has_unmodeled_dynamics(name):
    """The acceptance band: nominal RNEA explains much but not all of the torque."""
    ds = collect.collect_dataset(name, samples=2000, seed=7, progress=False)
    p = plant.make_plant(name)
    nmse = ((p.rnea(ds.q, ds.qd, ds.qdd) - ds.tau) ** 2).mean(0) / ds.tau.var(0)
    assert 0.002 < nmse.mean() < 0.8
    assert np.all(ds.q.max(0) - ds.q.min(0) > 0.1)
    s = collect.summarize(ds, p)
    assert s["persistence"] < s["nominal_rnea"]
    # torque noise is on: extrapolation (which doubles noise) loses to persistence
    assert s["extrapolation"] > s["persistence"]


@pytest.mark.parametrize("name", PLANTS)
def test_servo_does_not_chatter(name):
    """Noiseless default run: the 100 Hz torque is smooth (a chattering loop flips it every period)."""
    prof = dataclasses.replace(plant.PLANTS[name].profiles["default"], name="quiet", tau_noise_std=(0.0,) * 7)
    ds = collect.collect_from_plant(plant.make_plant(name, prof), samples=600, seed=2, progress=False)
    step = ((ds.tau[1:] - ds.tau[:-1]) ** 2).mean(0) / ds.tau.var(0)
    assert step.max() < 2e-3, step
    assert ds.meta["saturated_servo_steps"] == 0
    assert np.max(ds.meta["tracking_rmse_rad"]) < 0.15


def test_collection_rejects_bad_sizes():
    with pytest.raises(NircError, match="samples"):
        collect.collect_dataset("icub", samples=3, progress=False)
    with pytest.raises(NircError, match="seed"):
        collect.collect_dataset("icub", samples=50, seed=-1, progress=False)
    with pytest.raises(NircError, match="valid plants"):
        collect.collect_dataset("nao", samples=50, progress=False)


def test_train_end_defaults():
    assert collect.default_samples("icub") == (7958, 5271)
    assert collect.default_samples("baxter") == (19992, 15000)
    p = plant.make_plant("icub")
    assert collect.train_end_for(p, 7958) == 5271
    assert collect.train_end_for(p, 2000) == round(2000 * 5271 / 7958)


def test_default_episodes_are_fresh_starts_and_the_test_split_is_whole_runs(tmp_path, capsys, monkeypatch):
    # one run per 40 s; the paper's sizes stay one (iCub) and four (Baxter) runs
    assert [collect.default_episodes(n) for n in (120, 7958, 19992, 200_000)] == [1, 1, 4, 50]
    assert collect.split_at_episode(150_060, [4000] * 50) == 152_000  # the nearest boundary
    assert collect.split_at_episode(90, [100]) == 90  # one run: the fraction
    assert collect.split_at_episode(5, [200, 200]) == 200  # never an empty split
    ds = collect.collect_dataset("icub", 600, progress=False, episodes=3, workers=1)
    assert ds.train_end == 400 and ds.episode_starts().tolist() == [0, 200, 400]
    assert ds.test_indices().min() >= 400
    # the command line's default: episodes from the sample count (runs of 150 samples here)
    monkeypatch.setattr(collect, "EPISODE_SAMPLES", 150)
    run_data_command("icub", 300, 5, "default", tmp_path / "d.npz", progress=False, workers=1)
    assert "2 episode(s)" in capsys.readouterr().out
    assert load_dataset(tmp_path / "d.npz").episode_starts().tolist() == [0, 150]


def test_run_data_command_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "sub" / "d.npz"
    run_data_command("icub", 120, 5, "default", out, progress=False)
    line = capsys.readouterr().out.strip()
    assert str(out) in line and "nominal RNEA" in line and "persistence" in line
    assert len(line.splitlines()) == 1
    ds = load_dataset(out)
    assert ds.n == 120 and ds.meta["seed"] == 5 and ds.meta["source"] == "mujoco"
    assert [p.name for p in out.parent.iterdir()] == ["d.npz"]  # no temp files left


def test_same_seed_gives_a_byte_identical_file(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    run_data_command("baxter", 60, 9, "default", a, progress=False)
    run_data_command("baxter", 60, 9, "default", b, progress=False)
    assert a.read_bytes() == b.read_bytes()
