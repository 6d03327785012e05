"""3-D serial chains (jgsmc.plants.chain / spatial / dh / urdf / library) against Pinocchio.

Every comparison is at a few random states, evaluated eagerly under ``vmap`` (no
jit: a 7-axis ABA compiles in seconds, and each model here is a new program).
Tolerances are relative to the largest entry of the reference (floor 1).
"""

from __future__ import annotations

import math
import re
import sys
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("pinocchio")  # in the test extra (pin); skipped where it is missing

import pinocchio as pin  # noqa: E402
from helpers import planar_chain  # noqa: E402

from jgsmc import dynamics  # noqa: E402
from jgsmc.plants import library, spatial, two_link  # noqa: E402
from jgsmc.plants.chain import (  # noqa: E402
    IDENTITY,
    ChainModel,
    ChainPlant,
    chain_params,
    joint_torque_limits,
    with_actuators,
)
from jgsmc.plants.dh import DH, chain_from_dh, params_from_dh  # noqa: E402
from jgsmc.plants.params import add_payload, paper_arm  # noqa: E402
from jgsmc.plants.urdf import load_urdf  # noqa: E402

TOL = 1e-10
N_STATES = 3


def _full(i6):
    xx, yy, zz, xy, xz, yz = (float(x) for x in i6)
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def _random_inertia(rng, scale=0.05):
    a = rng.normal(size=(3, 3))
    s = scale * a @ a.T + 0.01 * np.eye(3)
    return [s[0, 0], s[1, 1], s[2, 2], s[0, 1], s[0, 2], s[1, 2]]


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (N_STATES, n))
    return q, *(rng.normal(0.0, 1.0, (N_STATES, n)) for _ in range(3))


def _ours(model, p, states):
    def one(q, dq, ddq, tau):
        return dict(
            crba=spatial.crba(model, p, q),
            rnea=spatial.rnea(model, p, q, dq, ddq),
            bias=spatial.bias(model, p, q, dq),
            gravity=spatial.gravity(model, p, q),
            aba=spatial.aba(model, p, q, dq, tau),
        )

    return {k: np.asarray(v) for k, v in jax.vmap(one)(*map(jnp.asarray, states)).items()}


def _theirs(pm, states, to_pin=lambda q: q):
    pd = pm.createData()
    out = {k: [] for k in ("crba", "rnea", "bias", "gravity", "aba")}
    for q, dq, ddq, tau in zip(*states, strict=True):
        qp = to_pin(q)
        d = pin.crba(pm, pd, qp)
        out["crba"].append(np.triu(d) + np.triu(d, 1).T)
        out["rnea"].append(pin.rnea(pm, pd, qp, dq, ddq).copy())
        out["bias"].append(pin.nonLinearEffects(pm, pd, qp, dq).copy())
        out["gravity"].append(pin.computeGeneralizedGravity(pm, pd, qp).copy())
        out["aba"].append(pin.aba(pm, pd, qp, dq, tau).copy())
    return {k: np.array(v) for k, v in out.items()}


def _assert_close(ours, theirs, tol=TOL):
    for k, ref in theirs.items():
        err = np.abs(ours[k] - ref).max() / max(1.0, np.abs(ref).max())
        assert err < tol, f"{k}: relative error {err:.1e}"


def _to_pin_model(model, p):
    """A Pinocchio model of a ChainModel, joint by joint (unaligned joints for any axis)."""
    pm, parent = pin.Model(), 0
    for i in range(model.n):
        axis = np.array(model.axes[i])
        if model.joint_types[i] == "revolute":
            joint = pin.JointModelRevoluteUnaligned(axis)
        else:
            joint = pin.JointModelPrismaticUnaligned(axis)
        rot = np.array(model.rotations[i]).reshape(3, 3)
        placement = pin.SE3(rot, np.array(model.translations[i]))
        parent = pm.addJoint(parent, joint, placement, model.joint_names[i])
        inertia = pin.Inertia(float(p.mass[i]), np.asarray(p.com[i]), _full(p.inertia[i]))
        pm.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
    pm.armature = np.asarray(p.armature)
    pm.gravity = pin.Motion(np.asarray(p.gravity), np.zeros(3))
    return pm


def _with_armature(pm, p, seed):
    armature = np.random.default_rng(seed).uniform(0.0, 0.5, p.n)
    pm.armature = armature
    return p._replace(armature=jnp.asarray(armature))


# --- the shipped URDF models ---------------------------------------------------------


def _urdf(*parts):
    return str(library.robots_dir().joinpath(*parts))


PANDA = ("panda_description", "urdf", "panda.urdf")
UR5 = ("ur_description", "urdf", "ur5_robot.urdf")


def _panda_pin(hand=True):
    if hand:
        full = pin.buildModelFromUrdf(_urdf(*PANDA))
        fingers = [full.getJointId(j) for j in ("panda_finger_joint1", "panda_finger_joint2")]
        return pin.buildReducedModel(full, fingers, pin.neutral(full))
    tree = ET.parse(_urdf(*PANDA)).getroot()
    gone = {"panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_hand_tcp"}
    for el in list(tree):
        child = el.find("child")
        if (el.tag == "link" and el.get("name") in gone) or (
            el.tag == "joint" and child is not None and child.get("link") in gone
        ):
            tree.remove(el)
    return pin.buildModelFromXML(ET.tostring(tree, encoding="unicode"))


@pytest.mark.parametrize("hand", [True, False])
@pytest.mark.slow
def test_panda_matches_pinocchio(hand):
    model, p = library.panda(hand=hand)
    assert model.n == 7 and model.link_names[-1] == "panda_link7"
    pm = _panda_pin(hand)
    p = _with_armature(pm, p, seed=1)
    states = _states(7, seed=2)
    _assert_close(_ours(model, p, states), _theirs(pm, states))
    # the flange is panda_link8, 0.107 m along link 7's z
    assert model.flange_translation == (0.0, 0.0, 0.107)


@pytest.mark.slow
def test_gear_and_rotor_inertia_are_pinocchios_armature():
    """Reflected rotor inertia G^2 J_m on D's diagonal: Pinocchio's model.armature."""
    model, p = library.ur5()
    gear = np.array([101.0, 101.0, 101.0, -121.0, 121.0, 50.0])  # sign: the motor's direction
    rotor = np.array([3.0e-5, 3.0e-5, 2.0e-5, 1.0e-5, 1.0e-5, 0.5e-5])
    pm = pin.buildModelFromUrdf(_urdf(*UR5))
    pm.armature = gear**2 * rotor
    ours = with_actuators(p, gear, rotor)
    np.testing.assert_allclose(ours.armature, pm.armature, rtol=1e-15)
    states = _states(6, seed=4)
    mine = _ours(model, ours, states)
    _assert_close(mine, _theirs(pm, states))
    # the armature is the whole difference in D (Pinocchio's D without it)
    pm.armature = np.zeros(6)
    plain = _theirs(pm, states)["crba"]
    reflected = np.broadcast_to(np.diag(gear**2 * rotor), plain.shape)
    np.testing.assert_allclose(mine["crba"] - plain, reflected, rtol=1e-10, atol=1e-10)
    # motor-side limits reach the joint times |G|; the smaller of both sides wins
    limits = joint_torque_limits(gear, motor=0.5, joint=[40.0] * 6)
    np.testing.assert_allclose(limits, np.minimum(np.abs(gear) * 0.5, 40.0), rtol=1e-15)
    assert np.isinf(np.asarray(joint_torque_limits(n=6))).all()


@pytest.mark.slow
def test_aba_derivatives_match_pinocchio():
    """d ddq / d(q, dq, tau) by jacfwd and jacrev (through the ABA's RNEA-based JVP)
    against pinocchio.computeABADerivatives, Panda with armature."""
    model, p = library.panda()
    pm = _panda_pin()
    p = _with_armature(pm, p, seed=18)
    q, dq, _, tau = (x[0] for x in _states(7, seed=19))
    pd = pm.createData()
    refs = [np.array(x) for x in pin.computeABADerivatives(pm, pd, q, dq, tau)]
    refs[2] = np.triu(refs[2]) + np.triu(refs[2], 1).T  # Minv: Pinocchio fills the upper half

    def f(q, dq, tau):
        return spatial.aba(model, p, q, dq, tau)

    args = tuple(map(jnp.asarray, (q, dq, tau)))
    for jac in (jax.jacfwd, jax.jacrev):
        ours = jac(f, argnums=(0, 1, 2))(*args)
        for mine, ref in zip(ours, refs, strict=True):
            assert np.abs(np.asarray(mine) - ref).max() < 1e-9 * max(1.0, np.abs(ref).max())


@pytest.mark.slow
def test_ur5_matches_pinocchio():
    model, p = library.ur5()
    pm = pin.buildModelFromUrdf(_urdf(*UR5))
    p = _with_armature(pm, p, seed=3)
    states = _states(6, seed=4)
    _assert_close(_ours(model, p, states), _theirs(pm, states))
    # the flange: tool0's frame, against Pinocchio's forward kinematics
    pd = pm.createData()
    q = states[0][0]
    pin.framesForwardKinematics(pm, pd, q)
    rot, pos = spatial.forward_kinematics(model, jnp.asarray(q))
    ref = pd.oMf[pm.getFrameId("tool0")]
    np.testing.assert_allclose(rot[-1], ref.rotation, atol=1e-12)
    np.testing.assert_allclose(pos[-1], ref.translation, atol=1e-12)


@pytest.mark.slow
def test_puma560_matches_the_robotics_toolbox():
    """Corke's Robotics Toolbox prints, for p560 at qn = (0, pi/4, pi, 0, pi/4, 0),
    inertia(qn) and gravload(qn) to 4 decimals (Robotics, Vision and Control, Ch. 9)."""
    model, p = library.puma560()
    qn = jnp.array([0.0, math.pi / 4, math.pi, 0.0, math.pi / 4, 0.0])
    d = np.asarray(spatial.crba(model, p, qn))
    upper = {(0, 0): 3.6594, (0, 1): -0.4044, (0, 2): 0.1006, (0, 3): -0.0025, (1, 1): 4.4137,
             (1, 2): 0.3509, (1, 4): 0.0024, (2, 2): 0.9378, (2, 4): 0.0015, (3, 3): 0.1925,
             (4, 4): 0.1713, (5, 5): 0.1941}  # fmt: skip
    ref = np.zeros((6, 6))
    for (i, j), v in upper.items():
        ref[i, j] = ref[j, i] = v
    np.testing.assert_allclose(d, ref, atol=5e-5)
    g = np.asarray(spatial.gravity(model, p, qn))
    np.testing.assert_allclose(g, [0.0, 31.6399, 6.0351, 0.0, 0.0283, 0.0], atol=5e-5)


# --- DH arms and arbitrary axes --------------------------------------------------------


def _rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1.0, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def _tz(d):
    t = np.eye(4)
    t[2, 3] = d
    return t


def _tx(a):
    t = np.eye(4)
    t[0, 3] = a
    return t


def _se3(t):
    return pin.SE3(t[:3, :3].copy(), t[:3, 3].copy())


def _random_dh(rng, n):
    kinds = ["revolute"] + list(rng.choice(["revolute", "prismatic"], n - 1, p=[0.6, 0.4]))
    if "prismatic" not in kinds:
        kinds[-1] = "prismatic"
    rows = [
        DH(
            a=float(rng.uniform(-0.5, 0.5)),
            alpha=float(rng.choice([0.0, math.pi / 2, -math.pi / 2, rng.uniform(-3, 3)])),
            d=float(rng.uniform(-0.4, 0.4)),
            theta=float(rng.uniform(-1, 1)),
            kind=str(k),
        )
        for k in kinds
    ]
    mass = rng.uniform(0.5, 5.0, n)
    com = rng.normal(0.0, 0.2, (n, 3))
    inertia = np.array([_random_inertia(rng) for _ in range(n)])
    return rows, mass, com, inertia


def _dh_pin(rows, convention, mass, com, inertia, armature):
    """Pinocchio model of a DH table built from the DH formulas, with each link's
    inertia given in its DH frame (Pinocchio moves it to the joint frame)."""
    pm, parent, prev = pin.Model(), 0, np.eye(4)
    for i, r in enumerate(rows):
        joint = pin.JointModelRZ() if r.kind == "revolute" else pin.JointModelPZ()
        if convention == "standard":
            placement, body = prev, _rz(r.theta) @ _tz(r.d) @ _tx(r.a) @ _rx(r.alpha)
            prev = body
        else:
            placement, body = _rx(r.alpha) @ _tx(r.a) @ _rz(r.theta) @ _tz(r.d), np.eye(4)
        parent = pm.addJoint(parent, joint, _se3(placement), f"j{i}")
        pm.appendBodyToJoint(parent, pin.Inertia(mass[i], com[i], _full(inertia[i])), _se3(body))
    pm.armature = np.asarray(armature)
    return pm


def _dh_tip(rows, convention, q):
    t = np.eye(4)
    for r, qi in zip(rows, q, strict=True):
        theta = r.theta + (qi if r.kind == "revolute" else 0.0)
        d = r.d + (qi if r.kind == "prismatic" else 0.0)
        if convention == "standard":
            t = t @ _rz(theta) @ _tz(d) @ _tx(r.a) @ _rx(r.alpha)
        else:
            t = t @ _rx(r.alpha) @ _tx(r.a) @ _rz(theta) @ _tz(d)
    return t


@pytest.mark.parametrize(
    "n, convention, seed", [(3, "standard", 0), (5, "modified", 1), (7, "standard", 2)]
)
@pytest.mark.slow
def test_random_dh_arm_matches_pinocchio(n, convention, seed):
    rng = np.random.default_rng(seed)
    rows, mass, com, inertia = _random_dh(rng, n)
    armature = rng.uniform(0.0, 0.3, n)
    model = chain_from_dh(rows, convention)
    p = params_from_dh(rows, mass, com, inertia, convention=convention, armature=armature)
    states = _states(n, seed=seed + 10)
    pm = _dh_pin(rows, convention, mass, com, inertia, armature)
    _assert_close(_ours(model, p, states), _theirs(pm, states))
    rot, pos = spatial.forward_kinematics(model, jnp.asarray(states[0][0]))
    tip = _dh_tip(rows, convention, states[0][0])
    np.testing.assert_allclose(rot[-1], tip[:3, :3], atol=1e-12)
    np.testing.assert_allclose(pos[-1], tip[:3, 3], atol=1e-12)


def _random_chain(rng, n):
    types = tuple(str(t) for t in rng.choice(["revolute", "prismatic"], n, p=[0.7, 0.3]))
    axes, rots = [], []
    for _ in range(n):
        a = rng.normal(size=3)
        axes.append(tuple(a / np.linalg.norm(a)))
        qr, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        rots.append(tuple((qr * np.sign(np.linalg.det(qr))).ravel()))
    trans = tuple(tuple(rng.normal(0.0, 0.3, 3)) for _ in range(n))
    model = ChainModel(types, tuple(axes), tuple(rots), trans, gravity=tuple(rng.normal(0, 5, 3)))
    inertia = [_random_inertia(rng) for _ in range(n)]
    p = chain_params(
        model, rng.uniform(0.5, 5, n), rng.normal(0, 0.2, (n, 3)), inertia, rng.uniform(0, 0.5, n)
    )
    return model, p


@pytest.mark.slow
def test_arbitrary_axes_match_pinocchio():
    model, p = _random_chain(np.random.default_rng(5), 6)
    states = _states(6, seed=6)
    _assert_close(_ours(model, p, states), _theirs(_to_pin_model(model, p), states))


@pytest.mark.slow
def test_add_payload_matches_a_body_fixed_at_the_flange():
    rng = np.random.default_rng(7)
    rows, mass, com, inertia = _random_dh(rng, 4)
    model = chain_from_dh(rows, "standard", tool=(np.eye(3)[[1, 2, 0]], (0.1, -0.05, 0.2)))
    p = params_from_dh(rows, mass, com, inertia)
    pay_m, pay_c, pay_i = 1.3, np.array([0.02, 0.05, -0.1]), np.array(_random_inertia(rng))
    loaded = add_payload(p, pay_m, pay_c, pay_i, frame=model.flange)
    pm = _to_pin_model(model, p)
    flange = pin.SE3(
        np.array(model.flange_rotation).reshape(3, 3), np.array(model.flange_translation)
    )
    pm.appendBodyToJoint(pm.njoints - 1, pin.Inertia(pay_m, pay_c, _full(pay_i)), flange)
    states = _states(4, seed=8)
    _assert_close(_ours(model, loaded, states), _theirs(pm, states))
    point = add_payload(p, 0.0, frame=model.flange)
    np.testing.assert_allclose(point.inertia, p.inertia, atol=1e-15)


# --- URDF details: fixed joints with rpy, continuous joints --------------------------

_URDF = """<?xml version="1.0"?>
<robot name="test_arm">
  <link name="world"/>
  <link name="base"><inertial><mass value="2"/><inertia ixx="1" iyy="1" izz="1"
    ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="mount" type="fixed"><parent link="world"/><child link="base"/>
    <origin xyz="0.1 0 0.3" rpy="0.1 0.2 0.3"/></joint>
  <link name="l1"><inertial><origin xyz="0.01 0.02 0.1" rpy="0.3 -0.2 0.5"/><mass value="3"/>
    <inertia ixx="0.05" iyy="0.04" izz="0.02" ixy="0.001" ixz="-0.002" iyz="0.003"/>
    </inertial></link>
  <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0 0 0.4"/><axis xyz="0 0 1"/></joint>
  <link name="bracket"><inertial><origin xyz="0.05 0 0.02" rpy="0.7 0 0"/><mass value="0.8"/>
    <inertia ixx="0.003" iyy="0.002" izz="0.004" ixy="0" ixz="0.0005" iyz="0"/></inertial></link>
  <joint name="weld" type="fixed"><parent link="l1"/><child link="bracket"/>
    <origin xyz="0.1 0.05 0.3" rpy="1.2 -0.4 0.9"/></joint>
  <link name="sensor"><inertial><origin xyz="0 0.03 0" rpy="0 0 0"/><mass value="0.4"/>
    <inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="sensor_mount" type="fixed"><parent link="l1"/><child link="sensor"/>
    <origin xyz="-0.05 0 0.1" rpy="0 0.3 0"/></joint>
  <link name="l2"><inertial><origin xyz="0.1 0 0" rpy="0 0 0"/><mass value="2"/>
    <inertia ixx="0.01" iyy="0.03" izz="0.03" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="bracket"/><child link="l2"/>
    <origin xyz="0 0 0.1" rpy="0.5 0.6 -0.7"/><axis xyz="0.3 -0.5 0.8"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <link name="l3"><inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="1"/>
    <inertia ixx="0.004" iyy="0.004" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j3" type="prismatic"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0 0" rpy="0 1.5707963267948966 0"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
  <link name="tool"/>
  <joint name="tool_mount" type="fixed"><parent link="l3"/><child link="tool"/>
    <origin xyz="0 0 0.12" rpy="0 0 1.0"/></joint>
</robot>
"""


@pytest.mark.slow
def test_urdf_fixed_joints_and_continuous_match_pinocchio():
    model, p = load_urdf(_URDF, "tool")
    assert model.joint_names == ("j1", "j2", "j3")
    assert model.joint_types == ("revolute", "revolute", "prismatic")
    pm = pin.buildModelFromXML(_URDF)
    p = _with_armature(pm, p, seed=9)
    assert pm.nq == 4  # the continuous joint is (cos, sin) in Pinocchio

    def to_pin(q):
        return np.array([math.cos(q[0]), math.sin(q[0]), q[1], q[2]])

    states = _states(3, seed=10)
    _assert_close(_ours(model, p, states), _theirs(pm, states, to_pin))
    pd = pm.createData()
    pin.framesForwardKinematics(pm, pd, to_pin(states[0][0]))
    rot, pos = spatial.forward_kinematics(model, jnp.asarray(states[0][0]))
    np.testing.assert_allclose(rot[-1], pd.oMf[pm.getFrameId("tool")].rotation, atol=1e-12)
    np.testing.assert_allclose(pos[-1], pd.oMf[pm.getFrameId("tool")].translation, atol=1e-12)


# --- the planar two-link arm as a special case ---------------------------------------


@pytest.mark.parametrize("plane", ["xz", "xy"])
@pytest.mark.slow
def test_two_link_special_case(plane):
    arm = paper_arm()
    model, p = planar_chain(arm, plane)
    plant = ChainPlant(model)
    rng = np.random.default_rng(11)
    for q, dq in zip(rng.uniform(-3, 3, (3, 2)), rng.normal(0, 2, (3, 2)), strict=True):
        q, dq = jnp.asarray(q), jnp.asarray(dq)
        for ours, ref in (
            (plant.mass_matrix(p, q), two_link.mass_matrix(arm, q)),
            (plant.gravity(p, q), two_link.gravity(arm, q)),
            (plant.coriolis(p, q, dq), two_link.coriolis(arm, q, dq)),
            (plant.potential_energy(p, q), two_link.potential_energy(arm, q)),
        ):
            np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12)


# --- structure: symmetry, positive definiteness, skew symmetry ----------------------


@pytest.mark.slow
def test_mass_matrix_symmetric_positive_definite():
    for model, p in (
        library.puma560(),
        library.panda(),
        _random_chain(np.random.default_rng(12), 5),
    ):
        states = _states(model.n, seed=13)
        d = np.asarray(jax.vmap(lambda q, m=model, p=p: spatial.crba(m, p, q))(states[0]))
        np.testing.assert_array_equal(d, np.swapaxes(d, 1, 2))
        assert (np.linalg.eigvalsh(d) > 0).all(), model.name


@pytest.mark.slow
def test_coriolis_makes_ddot_minus_2c_skew():
    model, p = _random_chain(np.random.default_rng(14), 5)
    plant = ChainPlant(model)
    q, dq = (jnp.asarray(x[0]) for x in _states(5, seed=15)[:2])
    _, d_dot = jax.jvp(lambda q: plant.mass_matrix(p, q), (q,), (dq,))
    n = d_dot - 2 * plant.coriolis(p, q, dq)
    scale = np.abs(d_dot).max()
    assert np.abs(n + n.T).max() < 1e-12 * scale
    # V dq + G is the RNEA's bias
    bias = plant.coriolis(p, q, dq) @ dq + plant.gravity(p, q)
    np.testing.assert_allclose(bias, plant.bias(p, q, dq), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_plant_interface_is_static_and_consistent():
    model, p = library.panda()
    plant = ChainPlant(model)
    assert hash(plant) == hash(ChainPlant(library.panda()[0])) and plant.n == 7
    assert plant.name == "panda"
    q, dq, ddq, tau = (jnp.asarray(x[0]) for x in _states(7, seed=16))
    fd = plant.forward_dynamics(p, q, dq, tau)
    np.testing.assert_allclose(plant.inverse_dynamics(p, q, dq, fd), tau, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(dynamics.forward_dynamics(plant, p, q, dq, tau), fd, rtol=1e-10)


@pytest.mark.slow
def test_energy_of_a_passive_7_axis_arm_is_conserved():
    """The Panda (hand merged, armature) falling freely for 2 s, RK4 at 1 ms."""
    model, p = library.panda()
    p = p._replace(armature=jnp.full(7, 0.1))
    plant = ChainPlant(model)
    dt, steps = 1e-3, 2000

    def field(x):
        q, dq = x
        return dq, plant.forward_dynamics(p, q, dq, jnp.zeros(7))

    # Classical RK4 with its four stages as a loop over one copy of the vector field
    # (a quarter of the program to compile): stage i evaluates f(x + a_i dt k_{i-1})
    # and adds b_i k_i to the step.
    a = jnp.array([0.0, 0.5, 0.5, 1.0])
    b = jnp.array([1.0, 2.0, 2.0, 1.0]) / 6.0

    def step(x, _):
        def stage(carry, ab):
            acc, k = carry
            k = field(jax.tree.map(lambda xi, ki: xi + ab[0] * dt * ki, x, k))
            return (jax.tree.map(lambda s, ki: s + ab[1] * ki, acc, k), k), None

        zero = jax.tree.map(jnp.zeros_like, x)
        (acc, _), _ = jax.lax.scan(stage, (zero, zero), jnp.stack([a, b], axis=1))
        x = jax.tree.map(lambda xi, s: xi + dt * s, x, acc)
        return x, x

    rng = np.random.default_rng(17)
    x0 = (jnp.asarray(rng.uniform(-1.5, 1.5, 7)), jnp.asarray(rng.normal(0, 0.5, 7)))
    _, (qs, dqs) = jax.jit(lambda x: jax.lax.scan(step, x, None, length=steps))(x0)
    qs, dqs = jnp.concatenate([x0[0][None], qs]), jnp.concatenate([x0[1][None], dqs])

    def energies(q, dq):
        return 0.5 * dq @ plant.mass_matrix(p, q) @ dq, plant.potential_energy(p, q)

    kinetic, potential = (np.asarray(e) for e in jax.vmap(energies)(qs[::10], dqs[::10]))
    total = kinetic + potential
    assert kinetic.max() > 1.0  # the arm really moved
    drift = np.abs(total - total[0]).max()
    assert drift / abs(total[0]) < 1e-8
    assert drift / kinetic.max() < 1e-8


# --- bad models are refused ----------------------------------------------------------


def _chain(**kw):
    args = dict(
        joint_types=("revolute",),
        axes=((0.0, 0.0, 1.0),),
        rotations=(IDENTITY,),
        translations=((0.0, 0.0, 0.0),),
    )
    return ChainModel(**{**args, **kw})


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(joint_types=("spherical",)), "type 'spherical' is not supported"),
        (dict(axes=((0.0, 0.0, 2.0),)), "not a unit vector"),
        (dict(rotations=((1.0, 0, 0, 0, 1.0, 0, 0, 0, 2.0),)), "not a rotation"),
        (dict(rotations=((1.0, 0, 0, 0, 1.0, 0, 0, 0, -1.0),)), "reflection"),
        (dict(translations=((0.0, 0.0),)), "expected 3 finite numbers"),
        (dict(axes=()), "0 entries for 1 joints"),
        (dict(joint_types=(), axes=(), rotations=(), translations=()), "no joints"),
    ],
)
def test_bad_chain_models_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        _chain(**kw)


def test_bad_params_and_dh_are_refused():
    model = _chain()
    with pytest.raises(ValueError, match=r"ChainParams.com: shape \(3,\), expected \(1, 3\)"):
        chain_params(model, [1.0], [0.0, 0.0, 0.0], [[1.0] * 6])
    with pytest.raises(ValueError, match="convention 'craig' is not known"):
        chain_from_dh([DH()], "craig")
    with pytest.raises(ValueError, match="kind 'helical' is not supported"):
        chain_from_dh([DH(kind="helical")])


def _edit(xml, old, new):
    assert old in xml
    return xml.replace(old, new)


@pytest.mark.parametrize(
    "xml, tip, kw, message",
    [
        (_URDF, "nowhere", {}, "tip link 'nowhere' is not in the URDF"),
        (_URDF, "sensor", dict(root="l2"), "tip link 'sensor' is not below root link 'l2'"),
        (_URDF, "tool", dict(root="nothing"), "root link 'nothing' is not in the URDF"),
        (_edit(_URDF, 'name="j2" type="revolute"', 'name="j2" type="floating"'), "tool", {},
         "joint 'j2' on the chain from 'world' to 'tool' is 'floating'"),
        (_edit(_URDF, 'name="j2" type="revolute"', 'name="j2" type="planar"'), "tool", {},
         "joint 'j2' .* is 'planar'.*root='l2'"),
        (_edit(_URDF, 'name="sensor_mount" type="fixed"', 'name="sensor_mount" type="revolute"'),
         "tool", {}, r"joint 'sensor_mount' \(revolute\) moves link 'sensor' off the chain.*"
         r"lock=\{'sensor_mount': 0.0\}.*exclude=\['sensor'\]"),
        (re.sub(r'<link name="l3">.*?</link>', '<link name="l3"/>', _URDF, flags=re.S), "tool",
         {}, r"link 'l3' \(moved by joint 'j3'\) has no <inertial>"),
        (_edit(_URDF, '<axis xyz="0 0 1"/>\n    <limit', '<axis xyz="0 0 1"/><mimic joint="j1"/>\n'
               '    <limit'), "tool", {}, "joint 'j3' mimics 'j1'"),
        (_URDF, "tool", dict(exclude=["l2"]), "exclude: link 'l2' .* is on the chain"),
        (_URDF, "tool", dict(lock=["j9"]), "lock: joint 'j9' is not in the URDF"),
        (_URDF, "base", {}, "no revolute, continuous or prismatic joint between"),
    ],
)  # fmt: skip
def test_bad_urdfs_are_refused(xml, tip, kw, message):
    with pytest.raises(ValueError, match=message):
        load_urdf(xml, tip, **kw)


def test_branches_can_be_locked_or_excluded():
    xml = _edit(_URDF, 'name="sensor_mount" type="fixed"', 'name="sensor_mount" type="revolute"')
    xml = _edit(xml, '<origin xyz="-0.05 0 0.1" rpy="0 0.3 0"/>',
                '<origin xyz="-0.05 0 0.1" rpy="0 0.3 0"/><axis xyz="1 0 0"/>')  # fmt: skip
    locked, p_locked = load_urdf(xml, "tool", lock={"sensor_mount": 0.0})
    fixed, p_fixed = load_urdf(_URDF, "tool")
    np.testing.assert_allclose(p_locked.inertia, p_fixed.inertia, atol=1e-15)
    _, p_cut = load_urdf(xml, "tool", exclude=["sensor"])
    assert float(p_cut.mass[0]) == pytest.approx(float(p_fixed.mass[0]) - 0.4)
    # the panda's fingers hang off the flange: refused unless locked or excluded
    with pytest.raises(ValueError, match="panda_finger_joint1"):
        load_urdf(_urdf(*PANDA), "panda_link8")


def test_missing_files_and_optional_dependencies_are_named(monkeypatch):
    with pytest.raises(ValueError, match="does not exist"):
        load_urdf("/nonexistent/robot.urdf", "tool")
    monkeypatch.setitem(sys.modules, "yourdfpy", None)
    with pytest.raises(ImportError, match=r"pip install 'jgsmc\[urdf\]'"):
        load_urdf(_URDF, "tool")
    monkeypatch.setattr(library, "_candidates", lambda: [])
    with pytest.raises(FileNotFoundError, match="pip install example-robot-data"):
        library.panda()
