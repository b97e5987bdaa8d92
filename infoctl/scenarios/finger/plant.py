"""Simulated 2-DoF index finger touching one of four objects (MuJoCo), replacing the paper's
Shadow hand + BioTac of Experiment 2 (Section IV-B).

Notation and shapes
-------------------
- State ``x = [q3, qdot3, q4, qdot4]`` (4,): FFJ3 flexion (pushing, ``0 <= q3 <= pi/2``) and FFJ4
  abduction (rubbing, ``-pi/9 <= q4 <= pi/9``), angles in rad, velocities in rad/s.
- Input ``u = [u3, u4]`` (2,), ``u_j = q_j^desired - q_j`` (rad): each control step the plant sets the
  position controllers' set-points to ``q + u`` and holds them for ``dt = 0.01`` s (10 physics steps).
  Bounds ``|u3| <= pi/2``, ``|u4| <= 2 pi/9``: the largest error a set-point inside the joint range
  can produce (the span of each joint's range).
- Observation ``y = [P, K, R]`` (3,), one vector per control step, see *Tactile features*.

Geometry and actuation (MJCF produced by :func:`finger_xml`, shipped as ``models/finger.xml``)
-----------------------------------------------------------------------------------------------
The knuckle sits at ``(0, 0, 0.10)`` m. FFJ4 rotates about world z (positive moves the tip to +y),
FFJ3 about the knuckle's y axis (positive flexes the tip down). The finger is one rigid link of
length ``L = 0.095`` m (FFJ2/FFJ1 held straight) ending in a fingertip sphere of radius 9 mm, the only
geom that collides. At ``x0 = [pi/12, 0, 0, 0]`` the tip's lowest point touches the object's top
surface (zero force); flexing FFJ3 further pushes into the object, FFJ4 drags the tip sideways
(+-32 mm over the FFJ4 range) across it.

Each joint has a position actuator ``tau = clip(kp (q_des - q), -0.4, 0.4)`` N m with ``kp = 1`` N m/rad,
joint damping ``1`` N m s/rad, armature ``0.02`` kg m^2 and Coulomb friction ``0.01`` N m. This mimics
the slow pneumatic muscles: the response to a set-point step is heavily overdamped (velocity lag
``armature / damping = 20`` ms, position time constant ``damping / kp = 1`` s), and the torque
saturates for ``|u| > 0.4`` rad (top speed about 0.4 rad/s). The lag is in the mechanics, not in a
hidden filter, so ``x`` is a Markov state (what the NARX model of :mod:`infoctl.scenarios.finger.sysid` assumes).
With ``u`` constant the torque is constant, so ``u = [0.2, 0.3]`` moves the free finger at about
``[0.2, 0.29]`` rad/s and pushes with about 2.3 N once in contact.

Objects
-------
All four objects are in the file at the same place; :class:`FingerPlant` enables the collisions of
the selected one only (the others are disabled and drawn transparent). Contacts use elliptic
friction cones (so the normal stiffness does not depend on the friction coefficient), direct
``solref = (-k, -b)`` and a constant impedance ``solimp = (0.05, 0.05, 0.001)``; the object geoms
have ``priority = 1`` so their parameters, not the fingertip's, define each contact.

Why this impedance: a MuJoCo soft contact's acceleration is the mix ``a1 = (1 - d) a0 + d a_ref``
of the unconstrained acceleration ``a0`` (which carries the actuator torque) and the reference
``a_ref = -b v - k r`` (penetration r, its rate v), so the fraction d of the contact force
follows the applied torque rather than the state. With ``d = 0.5`` (a first version) half of it
did: at a given state the pressure depended on the input, and the GP ``y = g(x, theta)`` fitted
0.67-0.70 N of noise on P (sensor noise: 0.02 N). With ``d = 0.05`` the force is, to 95 %, the
spring-damper reaction to the indentation and its rate, a function of the state. The fingertip
is soft, like the BioTac's elastomer skin over fluid: ``k`` is set for a stiffness felt at the tip
(skin in series with the object, chosen) of about 800 (tumbler), 130 (sponge), 400 (paper cup) and
650 N/m per contact (bumpy cup), ``k = k_eff d (1 - d) / 5.125 * 6`` (the factor measured), and
``b = 2 zeta sqrt(k)`` with damping ratios zeta = 1, 3 (damped), 0.3 (springy), 1.

=========  ===============================  =========  =========  =====
object     shape (top at the tip at x0)     solref k   solref b   mu
=========  ===============================  =========  =========  =====
tumbler    capsule r=35 mm along y, smooth  44.5       13.3       0.25
sponge     box 60 x 120 x 40 mm             7.23       16.1       1.0
papercup   capsule r=40 mm along y          22.2       2.83       0.5
bumpycup   capsule r=35 mm, 20 ridges       36.1       12.0       0.25
=========  ===============================  =========  =========  =====

Measured with constant ``u = [0.2, 0]`` for 1 s from ``x0`` (noise-free): q3 advances by 0.043
(tumbler), 0.069 (sponge, still creeping), 0.084 (paper cup) and 0.025 rad (bumpy cup, whose tip
rests on two or three ridges at once, each a contact of its own) at P = 2.09, 1.46, 1.91 and
2.19 N: an indentation of 2-8 mm, 0.02-0.09 rad of q3, over which P rises smoothly.

The bumpy cup's ridges are capsules of radius 1.5 mm along x (across the rubbing direction), every
5 mm in y, whose tops are at the tip at x0 and stand 1 mm above the cup's surface.

Tactile features (``dy = 3``)
-----------------------------
At every 1 kHz physics step the plant sums the contact forces on the fingertip into a world-frame
force ``F`` (force of the object on the tip) and takes the penetration ``d = max(0, -dist)`` (m)
over the tip's contacts. With ``Fn = F_z`` (normal: the push axis), ``Ft = |(F_x, F_y)|``
(tangential) and means over the 10 physics steps of one control step (``<.>``):

- ``P = <Fn>`` (N): pressure.
- ``K = <Fn> / (1000 <d> + 2)`` (N/mm): stiffness proxy, force per mm of indentation; the 2 mm
  offset keeps it finite at first touch and makes it rise smoothly over the first millimetres
  of indentation (a smaller offset puts a step into K at the contact onset). Soft objects give
  small K, stiff ones large.
- ``R = <Ft s> / (<Fn> + 0.05)`` (-): tangential-to-normal ratio while sliding, ``s = 1`` when the
  tip centre's horizontal speed exceeds ``V_SLIDE = 2`` mm/s (about |qdot4| > 0.02 rad/s) and 0
  otherwise; while rubbing it approaches the friction coefficient, ridges raise it (the tilted
  contact normal on a ridge's flank) and make it fluctuate. The gate: a sticking tip's tangential
  force is held by static friction and is whatever the past motion left (seen: R 0.2 +- 0.07 on
  the tumbler, 0.5 +- 0.24 on the sponge at rest), a memory of the history rather than a function
  of the current state, which the GP ``y = g(x, theta)`` can only treat as noise. The 0.05 N
  offset makes R vanish smoothly at first touch.

All three are exactly 0 without contact. Measurement noise ``y = y_true + N(0, diag(noise_std^2))``
with ``noise_std = (0.02 N, 0.02 N/mm, 0.01)`` by default, drawn from the passed
``numpy.random.Generator`` (no draws when ``rng`` is None). Typical magnitudes under pushing with
``u = [0.2, 0]`` held for 1 s: P 1.5-2.2 N; K 0.36 (tumbler), 0.52 (bumpy cup), 0.20 (paper cup),
0.18 (sponge); R while rubbing with ``u = [0.2, 0.3]``: 0.24 (tumbler), 0.33 (bumpy cup), 0.32
(paper cup), 0.97 (sponge).

Timing of ``ys`` in :meth:`FingerPlant.execute`: ``ys[t]`` for ``t >= 1`` is the window of the 10
physics steps that lead from ``x[t-1]`` to ``x[t]`` (the window ends at ``x[t]``). ``ys[0]`` is a
10 ms probe window at ``x0`` with ``u = 0`` after which the state is restored to ``x0`` exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np

__all__ = [
    "OBJECTS",
    "OBJECT_SETS",
    "FingerPlant",
    "finger_xml",
    "DEFAULT_XML",
    "X0",
    "DT",
    "NOISE_STD",
    "V_SLIDE",
    "Q_MIN",
    "Q_MAX",
    "U_MAX",
    "random_inputs",
]

DT = 0.01
PHYS_DT = 0.001
N_SUB = 10
X0 = np.array([np.pi / 12, 0.0, 0.0, 0.0])
Q_MIN = np.array([0.0, -np.pi / 9])
Q_MAX = np.array([np.pi / 2, np.pi / 9])
U_MAX = Q_MAX - Q_MIN
NOISE_STD = (0.02, 0.02, 0.01)
#: Tip speed (m/s) above which the tip counts as sliding for R (see the module docstring).
V_SLIDE = 0.002
#: Offsets that keep K and R finite at first touch (see the module docstring).
PEN_OFFSET_MM = 2.0
FN_OFFSET = 0.05
DEFAULT_XML = Path(__file__).resolve().parents[3] / "models" / "finger.xml"

KNUCKLE_HEIGHT = 0.10
LINK_LENGTH = 0.095
TIP_RADIUS = 0.009
_Q3_0 = float(X0[0])
#: Tip's lowest point at x0: every object's top surface is placed here.
X_TOP = LINK_LENGTH * np.cos(_Q3_0)
Z_TOP = KNUCKLE_HEIGHT - LINK_LENGTH * np.sin(_Q3_0) - TIP_RADIUS
_SOLIMP = "0.05 0.05 0.001 0.5 2"

#: The plant's objects: contact parameters solref (-k, -b) and sliding friction mu (see the tables
#: above), and the geometry: ``shape`` capsule (radius ``r`` along y), box (half sizes ``half``) or
#: sphere (radius ``r``), ridges every ``pitch`` m across the rubbing direction (0: smooth).
OBJECTS: dict[str, dict] = {
    "tumbler": {
        "k": 44.5,
        "b": 13.3,
        "mu": 0.25,
        "shape": "capsule",
        "r": 0.035,
        "pitch": 0.0,
        "rgba": "0.6 0.8 0.9 1",
        "note": "rigid, smooth glass; k_eff ~800 N/m with the skin, mu 0.25",
    },
    "sponge": {
        "k": 7.23,
        "b": 16.1,
        "mu": 1.0,
        "shape": "box",
        "half": (0.03, 0.06, 0.02),
        "pitch": 0.0,
        "rgba": "0.9 0.85 0.3 1",
        "note": "soft, damped, high friction; k_eff ~130 N/m, mu 1.0",
    },
    "papercup": {
        "k": 22.2,
        "b": 2.83,
        "mu": 0.5,
        "shape": "capsule",
        "r": 0.04,
        "pitch": 0.0,
        "rgba": "0.95 0.95 0.9 1",
        "note": "compliant, springy wall; k_eff ~400 N/m, mu 0.5",
    },
    "bumpycup": {
        "k": 36.1,
        "b": 12.0,
        "mu": 0.25,
        "shape": "capsule",
        "r": 0.035,
        "pitch": 0.005,
        "rgba": "0.8 0.4 0.4 1",
        "note": "stiff, k_eff ~650 N/m per contact, mu 0.25",
    },
    # the six of finger10 (chosen, a lab's object set: stiffness, damping, friction, texture, shape)
    "woodblock": {
        "k": 61.2,
        "b": 15.6,
        "mu": 0.45,
        "shape": "box",
        "half": (0.03, 0.06, 0.02),
        "pitch": 0.0,
        "rgba": "0.7 0.5 0.3 1",
        "note": "the stiffest, smooth, dry wood; k_eff ~1100 N/m, mu 0.45",
    },
    "rubberball": {
        "k": 13.9,
        "b": 3.73,
        "mu": 0.9,
        "shape": "sphere",
        "r": 0.03,
        "pitch": 0.0,
        "rgba": "0.3 0.6 0.3 1",
        "note": "a ball: curved both ways, springy (zeta 0.5), grippy; k_eff ~250 N/m, mu 0.9",
    },
    "finecup": {
        "k": 36.1,
        "b": 12.0,
        "mu": 0.25,
        "shape": "capsule",
        "r": 0.035,
        "pitch": 0.003,
        "rgba": "0.8 0.5 0.5 1",
        "note": "the bumpy cup's material with fine ridges; k_eff ~650 N/m per contact, mu 0.25",
    },
    "coarsecup": {
        "k": 36.1,
        "b": 12.0,
        "mu": 0.25,
        "shape": "capsule",
        "r": 0.035,
        "pitch": 0.008,
        "rgba": "0.7 0.3 0.3 1",
        "note": "the bumpy cup's material with coarse ridges; k_eff ~650 N/m per contact, mu 0.25",
    },
    "foamblock": {
        "k": 3.34,
        "b": 7.31,
        "mu": 0.7,
        "shape": "box",
        "half": (0.03, 0.06, 0.02),
        "pitch": 0.0,
        "rgba": "0.9 0.6 0.8 1",
        "note": "the softest, damped (zeta 2); k_eff ~60 N/m, mu 0.7",
    },
    "ribbedbox": {
        "k": 22.2,
        "b": 9.42,
        "mu": 0.6,
        "shape": "box",
        "half": (0.03, 0.06, 0.02),
        "pitch": 0.005,
        "rgba": "0.4 0.4 0.8 1",
        "note": "ridged plastic; k_eff ~400 N/m, mu 0.6",
    },
}
#: The object sets of the shipped scenarios (models/finger.toml, models/finger10.toml).
OBJECT_SETS: dict[str, tuple[str, ...]] = {
    "finger": ("tumbler", "sponge", "papercup", "bumpycup"),
    "finger10": tuple(OBJECTS),
}
_RIDGE_R, _RIDGE_H = 0.0015, 0.001


def _contact_attrs(name: str) -> str:
    p = OBJECTS[name]
    return (
        f'friction="{p["mu"]} 0.005 0.0001" priority="1" solref="{-p["k"]} {-p["b"]}" '
        f'solimp="{_SOLIMP}" contype="0" conaffinity="0"'
    )


def _object_xml(name: str) -> list[str]:
    """The geoms of one object, its top (or its ridges' tops) at the tip at x0."""
    f = lambda v: f"{v:.6f}"
    o = OBJECTS[name]
    pitch = o["pitch"]
    h = _RIDGE_H if pitch else 0.0
    note = o["note"]
    if pitch:
        note += (
            f"; ridges every {pitch * 1e3:.0f} mm across the rubbing direction, {_RIDGE_H * 1e3:.0f} mm high"
        )
    lines = [f"    <!-- {name}: {note} -->"]
    if o["shape"] == "capsule":
        geom = f'type="capsule" pos="{f(X_TOP)} 0 {f(Z_TOP - o["r"] - h)}" euler="1.5707963 0 0" size="{o["r"]} 0.05"'
    elif o["shape"] == "sphere":
        geom = f'type="sphere" pos="{f(X_TOP)} 0 {f(Z_TOP - o["r"] - h)}" size="{o["r"]}"'
    else:
        hx, hy, hz = o["half"]
        geom = f'type="box" pos="{f(X_TOP)} 0 {f(Z_TOP - hz - h)}" size="{hx} {hy} {hz}"'
    lines.append(f'    <geom name="{name}" {geom} rgba="{o["rgba"]}" {_contact_attrs(name)}/>')
    if pitch:
        n_ridge = int(round(0.045 / pitch))
        z = Z_TOP - _RIDGE_R
        for k in range(-n_ridge, n_ridge + 1):
            y = k * pitch
            lines.append(
                f'    <geom name="{name}_ridge{k + n_ridge}" type="capsule" '
                f'fromto="{f(X_TOP - 0.012)} {f(y)} {f(z)} {f(X_TOP + 0.012)} {f(y)} {f(z)}" size="{_RIDGE_R}" '
                f'rgba="{o["rgba"]}" {_contact_attrs(name)}/>'
            )
    return lines


def finger_xml() -> str:
    """The MJCF text of the finger and all objects of :data:`OBJECTS` (written to ``models/finger.xml``)."""
    f = lambda v: f"{v:.6f}"
    objs = [line for name in OBJECTS for line in _object_xml(name)]
    objects = "\n".join(objs)
    return f"""<!-- Generated by infoctl.scenarios.finger.plant.finger_xml(); regenerate with scripts/build_finger.py.
     2-DoF index finger (FFJ4 abduction, FFJ3 flexion) over four switchable objects; see the
     infoctl.scenarios.finger.plant module docstring for the parameters and the tactile features. -->
<mujoco model="infoctl_finger">
  <compiler angle="radian"/>
  <!-- 1 kHz; elliptic cones so that the normal stiffness does not depend on friction -->
  <option timestep="{PHYS_DT}" integrator="implicitfast" cone="elliptic" gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0"/>
    <!-- pneumatic-muscle-like joints: heavy damping and armature, a little Coulomb friction -->
    <joint type="hinge" limited="true" damping="1.0" armature="0.02" frictionloss="0.01"/>
  </default>
  <worldbody>
    <light pos="0 0 0.5" dir="0 0 -1"/>
    <geom name="palm" type="box" pos="-0.03 0 {KNUCKLE_HEIGHT}" size="0.02 0.03 0.01" rgba="0.3 0.3 0.3 1"/>
    <body name="knuckle" pos="0 0 {KNUCKLE_HEIGHT}">
      <joint name="FFJ4" axis="0 0 1" range="{f(Q_MIN[1])} {f(Q_MAX[1])}"/>
      <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
      <body name="proximal">
        <joint name="FFJ3" axis="0 1 0" range="{f(Q_MIN[0])} {f(Q_MAX[0])}"/>
        <geom name="link" type="capsule" fromto="0 0 0 {LINK_LENGTH} 0 0" size="0.008" mass="0.03"
              rgba="0.85 0.7 0.6 1"/>
        <!-- the only colliding finger geom; its contacts are the tactile sensor -->
        <geom name="tip" type="sphere" pos="{LINK_LENGTH} 0 0" size="{TIP_RADIUS}" mass="0.005" friction="0.1"
              contype="1" conaffinity="1" rgba="0.9 0.75 0.65 1"/>
        <site name="tip" pos="{LINK_LENGTH} 0 0" size="0.002"/>
      </body>
    </body>
{objects}
  </worldbody>
  <actuator>
    <!-- ctrl is the desired angle q + u; torque saturates at 0.4 N m -->
    <position name="FFJ3" joint="FFJ3" kp="1.0" forcelimited="true" forcerange="-0.4 0.4"/>
    <position name="FFJ4" joint="FFJ4" kp="1.0" forcelimited="true" forcerange="-0.4 0.4"/>
  </actuator>
  <sensor>
    <touch name="tip_touch" site="tip"/>
  </sensor>
</mujoco>
"""


def _check_object(obj: str | None) -> None:
    if obj is not None and obj not in OBJECTS:
        raise ValueError(f"unknown object {obj!r}; known objects: {', '.join(OBJECTS)} (or None)")


class FingerPlant:
    """The MuJoCo finger touching object ``obj`` (``None``: no object, free motion).

    Attributes: ``u_min``, ``u_max`` (2,), ``dt = 0.01``, ``objects`` (names), ``noise_std`` (3,).
    """

    objects: tuple[str, ...] = tuple(OBJECTS)
    dt: float = DT

    def __init__(
        self,
        obj: str | None,
        xml_path: str | Path | None = None,
        noise_std: tuple[float, float, float] | np.ndarray = NOISE_STD,
    ) -> None:
        _check_object(obj)
        self.noise_std = np.asarray(noise_std, dtype=float).reshape(-1)
        if self.noise_std.shape != (3,) or np.any(self.noise_std < 0):
            raise ValueError(f"noise_std must be 3 non-negative numbers, got {noise_std!r}")
        path = Path(xml_path) if xml_path is not None else DEFAULT_XML
        if xml_path is None and not path.exists():
            self.model = mujoco.MjModel.from_xml_string(finger_xml())
        else:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        self.data = mujoco.MjData(self.model)
        self.obj = obj
        self.u_max = U_MAX.copy()
        self.u_min = -U_MAX
        m = self.model
        self._qadr = np.array([m.joint("FFJ3").qposadr[0], m.joint("FFJ4").qposadr[0]])
        self._vadr = np.array([m.joint("FFJ3").dofadr[0], m.joint("FFJ4").dofadr[0]])
        self._act = np.array([m.actuator("FFJ3").id, m.actuator("FFJ4").id])
        self._tip = m.geom("tip").id
        self._tip_site = m.site("tip").id
        self._v6 = np.zeros(6)
        for g in range(m.ngeom):
            name = m.geom(g).name
            owner = name.split("_")[0]
            if owner in OBJECTS:
                on = owner == obj
                m.geom_contype[g] = 1 if on else 0
                m.geom_conaffinity[g] = 1 if on else 0
                m.geom_rgba[g, 3] = 1.0 if on else 0.0
        # the broad phase filters body pairs by the OR of their geoms' flags, fixed at compile time
        world = 0
        m.body_contype[world] = int(np.bitwise_or.reduce(m.geom_contype[m.geom_bodyid == world]))
        m.body_conaffinity[world] = int(np.bitwise_or.reduce(m.geom_conaffinity[m.geom_bodyid == world]))
        self._f6 = np.zeros(6)
        self.reset(X0)

    # -- state -------------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """The current state x (4,)."""
        d = self.data
        q, v = d.qpos[self._qadr], d.qvel[self._vadr]
        return np.array([q[0], v[0], q[1], v[1]])

    def reset(self, x0: np.ndarray | None = None) -> np.ndarray:
        """Put the finger at ``x0`` (4,) (default ``X0``) with the set-points at the angles."""
        x0 = X0 if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be 4 finite numbers [q3, qdot3, q4, qdot4], got {x0!r}")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = x0[[0, 2]]
        self.data.qvel[self._vadr] = x0[[1, 3]]
        self.data.ctrl[self._act] = x0[[0, 2]]
        mujoco.mj_forward(self.model, self.data)
        return self.state()

    # -- sensing -----------------------------------------------------------------------------
    def _tip_force(self) -> tuple[np.ndarray, float]:
        """World-frame force of the object on the tip (3,) and the penetration (m)."""
        m, d = self.model, self.data
        F = np.zeros(3)
        pen = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if c.geom1 != self._tip and c.geom2 != self._tip:
                continue
            mujoco.mj_contactForce(m, d, i, self._f6)
            # the contact force acts on geom2 along the frame; the tip gets its opposite if geom1
            fw = c.frame.reshape(3, 3).T @ self._f6[:3]
            F += -fw if c.geom1 == self._tip else fw
            pen = max(pen, -c.dist)
        return F, pen

    def _tip_speed(self) -> float:
        """Horizontal speed (m/s) of the fingertip centre over the (fixed) object."""
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._tip_site, self._v6, 0)
        return float(np.hypot(self._v6[3], self._v6[4]))

    @staticmethod
    def features(window: np.ndarray) -> np.ndarray:
        """Noise-free features [P, K, R] (3,) from a window (n, 3) of per-step [Fn, Ft, d]."""
        fn, ft, pen = window.mean(axis=0)
        fn = max(fn, 0.0)
        if fn <= 0.0:
            return np.zeros(3)
        return np.array([fn, fn / (1000.0 * pen + PEN_OFFSET_MM), ft / (fn + FN_OFFSET)])

    def _advance(self, u: np.ndarray, sense: bool) -> np.ndarray | None:
        d = self.data
        d.ctrl[self._act] = d.qpos[self._qadr] + u
        if not sense:
            mujoco.mj_step(self.model, d, nstep=N_SUB)
            return None
        w = np.empty((N_SUB, 3))
        for k in range(N_SUB):
            mujoco.mj_step(self.model, d)
            F, pen = self._tip_force()
            w[k] = F[2], np.hypot(F[0], F[1]) * (self._tip_speed() > V_SLIDE), pen
        return self.features(w)

    def _noisy(self, y: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        if rng is None:
            return y
        return y + self.noise_std * rng.standard_normal(3)

    def clip(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be 2 finite numbers [u3, u4], got {u!r}")
        return np.clip(u, self.u_min, self.u_max)

    def step(
        self, u: np.ndarray, rng: np.random.Generator | None = None, sense: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Apply ``u`` (2,) (clipped) for 10 ms; return ``x`` (4,) and the features (3,) of the
        window (noisy if ``rng`` is given; ``None`` if ``sense`` is False, which is faster)."""
        y = self._advance(self.clip(u), sense)
        return self.state(), (None if y is None else self._noisy(y, rng))

    def probe(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Features of a 10 ms window with ``u = 0`` from the current state, which is then restored."""
        d = self.data
        qpos, qvel, ctrl = d.qpos.copy(), d.qvel.copy(), d.ctrl.copy()
        qacc_ws = d.qacc_warmstart.copy()
        time = d.time
        y = self._advance(np.zeros(2), True)
        d.qpos[:], d.qvel[:], d.ctrl[:], d.qacc_warmstart[:] = qpos, qvel, ctrl, qacc_ws
        d.time = time
        mujoco.mj_forward(self.model, d)
        return self._noisy(y, rng)

    def start(self, x0: np.ndarray, rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
        """Stepwise interface: :meth:`reset` to ``x0`` and :meth:`probe`; returns x (4,) and y (3,)
        (as ``execute``'s first sample)."""
        x = self.reset(x0)
        return x, self.probe(rng)

    def advance(self, u, rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stepwise interface: :meth:`step` with ``u`` (clipped); returns x (4,), the applied u (2,)
        and y (3,) (as one step of ``execute``)."""
        u = self.clip(u)
        x, y = self.step(u, rng)
        return x, u, y

    def execute(
        self,
        policy: Callable[[int, np.ndarray], np.ndarray],
        x0: np.ndarray,
        T: int,
        rng: np.random.Generator | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run ``policy(t, x) -> u`` for ``T`` control steps from ``x0``.

        Returns ``xs`` (T+1, 4), ``us`` (T, 2) (the clipped inputs applied) and ``ys`` (T+1, 3):
        ``ys[0]`` from a 10 ms ``u = 0`` probe at ``x0``, ``ys[t]`` (t >= 1) from the window ending
        at ``xs[t]``. Noise is drawn from ``rng`` (None: noise-free).
        """
        if int(T) != T or T < 0:
            raise ValueError(f"T must be a non-negative integer, got {T!r}")
        T = int(T)
        xs = np.empty((T + 1, 4))
        us = np.empty((T, 2))
        ys = np.empty((T + 1, 3))
        xs[0] = self.reset(x0)
        ys[0] = self.probe(rng)
        for t in range(T):
            us[t] = self.clip(policy(t, xs[t].copy()))
            xs[t + 1], ys[t + 1] = self.step(us[t], rng)
        return xs, us, ys


#: Ranges of the random exploratory inputs (rad): mostly pushing, rubbing both ways.
RANDOM_U_LOW = np.array([-0.1, -0.4])
RANDOM_U_HIGH = np.array([0.4, 0.4])


def random_inputs(T: int, rng: np.random.Generator, hold: tuple[int, int] = (5, 30)) -> np.ndarray:
    """Random piecewise-constant inputs ``us`` (T, 2): each joint independently holds a value drawn
    uniformly in ``[RANDOM_U_LOW, RANDOM_U_HIGH]`` for a random number of steps in ``hold``."""
    us = np.empty((T, 2))
    for j in range(2):
        t = 0
        while t < T:
            k = int(rng.integers(hold[0], hold[1] + 1))
            us[t : t + k, j] = rng.uniform(RANDOM_U_LOW[j], RANDOM_U_HIGH[j])
            t += k
    return us


# ---------------------------------------------------------------------- kinematics and summaries
def tip_positions(xs: np.ndarray) -> np.ndarray:
    """Fingertip centre (m) in world coordinates for states ``xs`` (n, 4) -> (n, 3).

    The knuckle is at ``(0, 0, H)``; FFJ4 (``q4``) rotates about world z, FFJ3 (``q3``) about the
    rotated y axis, positive flexing the tip down: ``tip = knuckle + L (cos q3 cos q4,
    cos q3 sin q4, -sin q3)`` (geometry of :mod:`infoctl.scenarios.finger.plant`).
    """
    xs = np.atleast_2d(np.asarray(xs, float))
    q3, q4 = xs[:, 0], xs[:, 2]
    return np.c_[
        LINK_LENGTH * np.cos(q3) * np.cos(q4),
        LINK_LENGTH * np.cos(q3) * np.sin(q4),
        KNUCKLE_HEIGHT - LINK_LENGTH * np.sin(q3),
    ]


def plan_motion(x: np.ndarray, K: np.ndarray | None = None) -> dict:
    """How much each joint moves along a trajectory ``x`` (T+1, 4) and the largest gain |K|."""
    x = np.asarray(x, float)
    out = {
        "q3_range_rad": float(np.ptp(x[:, 0])),
        "q4_range_rad": float(np.ptp(x[:, 2])),
        "q3_min_max": [float(x[:, 0].min()), float(x[:, 0].max())],
        "q4_min_max": [float(x[:, 2].min()), float(x[:, 2].max())],
    }
    tips = tip_positions(x)
    out["tip_range_mm"] = (1e3 * np.ptp(tips, axis=0)).tolist()
    if K is not None:
        out["max_abs_gain"] = float(np.abs(K).max())
    return out
