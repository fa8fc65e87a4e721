"""The one module that speaks to pybullet: a thin wrapper owning one physics client."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from importlib import resources

import numpy as np


def _import_pybullet():
    """Import pybullet without its build-time banner (it would break one-line error
    messages and output piped from the CLI)."""
    try:
        fds = [sys.stdout.fileno(), sys.stderr.fileno()]
    except (AttributeError, OSError, ValueError):
        fds = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        import pybullet
    finally:
        for fd, keep in zip(fds, saved, strict=True):
            os.dup2(keep, fd)
            os.close(keep)
        os.close(devnull)
    return pybullet


pb = _import_pybullet()
from pybullet_utils.bullet_client import BulletClient  # noqa: E402  (after the quiet import)

TIMESTEP = 1.0 / 240.0


class _Client(BulletClient):
    """pybullet's ``BulletClient`` on a DIRECT simulation, its bound functions kept: its
    lookup builds a new ``functools.partial`` on every call, which cost 12% of a toss's
    time."""

    def __init__(self) -> None:
        # BulletClient's own __init__ passes options="", which makes pybullet print
        # "argv[0]=" on every connect; the rest is what it sets.
        self._shapes: dict = {}
        self._pid = os.getpid()
        self._client = pb.connect(pb.DIRECT)

    def __getattr__(self, name: str):
        attribute = super().__getattr__(name)
        if name != "disconnect":
            self.__dict__[name] = attribute  # later lookups find it without __getattr__
        return attribute


#: a solver batch size no world reaches: every island is solved in one batch
ONE_BATCH = 1 << 20


class Sim:
    """One headless PyBullet physics client (DIRECT) and the calls the simulator needs.

    Nothing else in sb3-toss imports pybullet: robot, scene, toss and perception code ask
    this class, so the physics client, its time step and its state live in one place.

    :param timestep: physics time step (s); 240 Hz is PyBullet's default
    :param gravity: gravity along world z (m/s^2)
    """

    def __init__(self, timestep: float = TIMESTEP, gravity: float = -9.81) -> None:
        #: pybullet's own client wrapper: every call goes to this simulation
        self.p = _Client()
        self.client = self.p._client  # the id, for direct pybullet calls (benchmarks)
        self.timestep = timestep
        self.gravity = gravity
        self.p.setTimeStep(timestep)
        self.p.setGravity(0.0, 0.0, gravity)
        # Deterministic pair order makes a replay after restoreState exact; 10 solver
        # iterations (default 50) hold resting boxes and cut the step cost by a third. The
        # solver takes every island in one batch and always runs all 10 iterations: which
        # islands share a batch depends on broadphase pairs left over from earlier tosses,
        # and both the batches and the early exit (it judges a whole batch's residual) made
        # a toss among boxes depend on the tosses before it.
        self.p.setPhysicsEngineParameter(
            deterministicOverlappingPairs=1,
            numSolverIterations=10,
            solverResidualThreshold=0.0,
            minimumSolverIslandSize=ONE_BATCH,
        )
        self.time = 0.0
        #: called after every physics step when set (recording frames, checking bodies)
        self.on_step: Callable[[], None] | None = None

    # -- lifecycle ---------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self.client >= 0:
            try:
                self.p.disconnect()
            except pb.error:
                pass
            self.client = -1

    def save_state(self) -> int:
        """Snapshot of all body states, for resets without rebuilding."""
        return self.p.saveState()

    def restore_state(self, state_id: int) -> None:
        """Return every body to a snapshot taken by :meth:`save_state`."""
        self.p.restoreState(stateId=state_id)

    def forget_motion(self, poses: dict[int, Sequence[float]]) -> None:
        """Give rigid bodies the hidden state of new ones, upright and at rest at ``poses``.

        Bullet keeps per body a world-frame inertia, updated only when the body is
        integrated, and the pose of its last step, which widens its broadphase box; a saved
        state restores neither, so both would carry over from one toss to the next. One
        step of the bodies alone in free space resets both; the caller restores its state
        afterwards, so the step costs nothing else (no callbacks, no time).
        """
        if not poses:
            return
        for body, position in poses.items():
            self.set_pose(body, position)
            self.wake(body)
        self.p.stepSimulation()

    def step(self, n: int = 1) -> None:
        """Advance the physics ``n`` steps."""
        step = self.p.stepSimulation  # bound once: the wrapper builds a partial per lookup
        for _ in range(n):
            step()
            if self.on_step is not None:
                self.on_step()
        self.time += n * self.timestep

    # -- bodies ------------------------------------------------------------------
    def load_asset(self, name: str, position: Sequence[float], yaw: float = 0.0) -> int:
        """Load a URDF shipped in ``sb3_toss/envs/assets`` with a fixed base."""
        path = resources.files("sb3_toss.envs") / "assets" / name
        with resources.as_file(path) as urdf:
            return self.p.loadURDF(
                str(urdf),
                basePosition=position,
                baseOrientation=pb.getQuaternionFromEuler((0.0, 0.0, yaw)),
                useFixedBase=True,
                flags=pb.URDF_USE_INERTIA_FROM_FILE,
            )

    def create_box(
        self,
        half_extents: Sequence[float],
        position: Sequence[float],
        mass: float = 0.0,
        rgba: Sequence[float] = (0.8, 0.6, 0.4, 1.0),
        friction: float = 0.5,
        ccd: bool = False,
        maximal: bool = True,
        restitution: float = 0.05,
        spinning: float = 0.001,
    ) -> int:
        """Create a box; ``mass=0`` makes it static.

        Boxes use maximal coordinates by default: dynamic ones because PyBullet's continuous
        collision detection acts on no others, static ones because they cost a fifth of what
        a static multibody costs per step. ``maximal=False`` is for a box that
        a constraint ties to the arm: a fixed constraint between a multibody link and a
        maximal-coordinates body drifts by centimetres in PyBullet 3.2.7.
        """
        col = self.p.createCollisionShape(pb.GEOM_BOX, halfExtents=half_extents)
        vis = self.p.createVisualShape(pb.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba)
        body = self.p.createMultiBody(
            baseMass=mass,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=position,
            useMaximalCoordinates=maximal,
        )
        self.p.changeDynamics(
            body,
            -1,
            lateralFriction=friction,
            restitution=restitution,
            rollingFriction=0.0,
            spinningFriction=spinning,
        )
        if ccd:
            radius = 0.5 * float(min(half_extents))
            self.p.changeDynamics(
                body,
                -1,
                ccdSweptSphereRadius=radius,
                contactProcessingThreshold=0.0,
                activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING,
            )
        return body

    def create_cylinder(
        self,
        radius: float,
        height: float,
        position: Sequence[float],
        rgba: Sequence[float] = (0.7, 0.72, 0.75, 1.0),
    ) -> int:
        """A static upright cylinder."""
        col = self.p.createCollisionShape(pb.GEOM_CYLINDER, radius=radius, height=height)
        vis = self.p.createVisualShape(
            pb.GEOM_CYLINDER,
            radius=radius,
            length=height,
            rgbaColor=rgba,
        )
        return self.p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=position,
            useMaximalCoordinates=True,
        )

    def set_friction(self, body: int, link: int, friction: float) -> None:
        self.p.changeDynamics(body, link, lateralFriction=friction)

    def set_mass(self, body: int, mass: float) -> None:
        """Change a body's mass; 0 makes it static (PyBullet then skips it in the solver)."""
        self.p.changeDynamics(body, -1, mass=float(mass))

    def keep_awake(self, body: int) -> None:
        """Never let a body sleep (until :meth:`wake` lets it again)."""
        self.p.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING)

    def wake(self, body: int) -> None:
        self.p.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_WAKE_UP)

    def set_color(self, body: int, rgba: Sequence[float], link: int = -1) -> None:
        self.p.changeVisualShape(body, link, rgbaColor=rgba)

    def pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """Base position and quaternion (x, y, z, w) of a body."""
        pos, orn = self.p.getBasePositionAndOrientation(body)
        return np.asarray(pos), np.asarray(orn)

    def set_pose(
        self, body: int, position: Sequence[float], orientation: Sequence[float] = (0, 0, 0, 1)
    ) -> None:
        self.p.resetBasePositionAndOrientation(body, position, orientation)
        self.p.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))

    def step_driven(
        self, drives: Sequence[tuple[int, int, list[float]]], step: int, n: int = 1
    ) -> None:
        """Steps ``step`` to ``step + n - 1``, kinematically driven bodies set before each.

        A drive is (body, first step, rows): from its first step on, row ``step - first``
        of ``rows`` (13 floats a row: position, quaternion, linear and angular velocity,
        flattened) is set as the body's base pose and velocity before the step.
        """
        # Bound once: the wrapper builds a partial per lookup, and this is the hot loop.
        p = self.p
        reset_pose, reset_velocity = p.resetBasePositionAndOrientation, p.resetBaseVelocity
        step_simulation = p.stepSimulation
        for k in range(step, step + n):
            for body, first, rows in drives:
                if k >= first:
                    i = 13 * (k - first)
                    reset_pose(body, rows[i : i + 3], rows[i + 3 : i + 7])
                    reset_velocity(body, rows[i + 7 : i + 10], rows[i + 10 : i + 13])
            step_simulation()
            if self.on_step is not None:
                self.on_step()
        self.time += n * self.timestep

    def set_inertia(
        self, body: int, link: int, mass: float, inertia_diagonal: Sequence[float]
    ) -> None:
        """Change a link's mass and principal inertias, without velocity damping."""
        self.p.changeDynamics(
            body,
            link,
            mass=float(mass),
            localInertiaDiagonal=list(inertia_diagonal),
            linearDamping=0.0,
            angularDamping=0.0,
        )

    def set_velocity(self, body: int, linear: Sequence[float], angular: Sequence[float]) -> None:
        self.p.resetBaseVelocity(body, linear, angular)

    def velocity(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        lin, ang = self.p.getBaseVelocity(body)
        return np.asarray(lin), np.asarray(ang)

    def motion(self, body: int) -> tuple[tuple, tuple, tuple]:
        """Base position, linear and angular velocity as plain tuples (for hot loops)."""
        pos, _ = self.p.getBasePositionAndOrientation(body)
        lin, ang = self.p.getBaseVelocity(body)
        return pos, lin, ang

    def contact_bodies(self, body: int) -> set[tuple[int, int]]:
        """(other body, other link) pairs currently touching ``body``."""
        return {(c[2], c[4]) for c in self.p.getContactPoints(bodyA=body)}

    def contact_links(self, body: int) -> set[tuple[int, int, int]]:
        """(own link, other body, other link) triples of ``body``'s current contacts."""
        return {(c[3], c[2], c[4]) for c in self.p.getContactPoints(bodyA=body)}

    def touching(self, body_a: int, body_b: int) -> bool:
        return bool(self.p.getContactPoints(body_a, body_b))

    def set_collision(self, body_a: int, link_a: int, body_b: int, link_b: int, on: bool) -> None:
        self.p.setCollisionFilterPair(body_a, body_b, link_a, link_b, int(on))

    # -- articulated bodies -------------------------------------------------------
    def joint_names(self, body: int) -> list[str]:
        n = self.p.getNumJoints(body)
        return [self.p.getJointInfo(body, j)[1].decode() for j in range(n)]

    def link_pose(self, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:
        """World pose of a link frame (the URDF link origin, not its centre of mass)."""
        state = self.p.getLinkState(body, link, computeForwardKinematics=True)
        return np.asarray(state[4]), np.asarray(state[5])

    def link_velocity(self, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:
        state = self.p.getLinkState(body, link, computeLinkVelocity=True)
        return np.asarray(state[6]), np.asarray(state[7])

    def reset_joints(self, body: int, joints: Sequence[int], positions: Sequence[float]) -> None:
        for j, q in zip(joints, positions, strict=True):
            self.p.resetJointState(body, j, float(q), 0.0)

    def joint_positions(self, body: int, joints: Sequence[int]) -> np.ndarray:
        states = self.p.getJointStates(body, joints)
        return np.array([s[0] for s in states])

    def joint_velocities(self, body: int, joints: Sequence[int]) -> np.ndarray:
        states = self.p.getJointStates(body, joints)
        return np.array([s[1] for s in states])

    def drive_joints(
        self,
        body: int,
        joints: Sequence[int],
        positions: Sequence[float],
        velocities: Sequence[float],
        forces: Sequence[float],
        position_gain: float = 0.3,
        velocity_gain: float = 1.0,
    ) -> None:
        """Joint motors track a position and velocity set-point (one trajectory sample)."""
        n = len(joints)
        self.p.setJointMotorControlArray(
            body,
            joints,
            pb.POSITION_CONTROL,
            targetPositions=positions,
            targetVelocities=velocities,
            forces=forces,
            positionGains=[position_gain] * n,
            velocityGains=[velocity_gain] * n,
        )

    def set_joint_damping(self, body: int, joints: Sequence[int], damping: float) -> None:
        for j in joints:
            self.p.changeDynamics(
                body,
                j,
                jointDamping=damping,
                linearDamping=0.0,
                angularDamping=0.0,
            )

    # -- constraints ----------------------------------------------------------------
    def create_fixed_constraint(
        self, parent: int, parent_link: int, child: int, parent_pivot: Sequence[float]
    ) -> int:
        """A fixed constraint, created inactive (zero force); see :meth:`set_constraint`.

        ``parent_pivot`` is in the parent link's centre-of-mass frame, as PyBullet takes it.
        """
        cid = self.p.createConstraint(
            parent,
            parent_link,
            child,
            -1,
            pb.JOINT_FIXED,
            (0, 0, 0),
            parent_pivot,
            (0, 0, 0),
        )
        self.p.changeConstraint(cid, maxForce=0.0)
        return cid

    def set_constraint(
        self,
        cid: int,
        max_force: float,
        child_pivot: Sequence[float] | None = None,
        child_orientation: Sequence[float] | None = None,
    ) -> None:
        """Move a constraint's child frame and cap its force (0 releases it)."""
        kwargs = {}
        if child_pivot is not None:
            kwargs["jointChildPivot"] = child_pivot
        if child_orientation is not None:
            kwargs["jointChildFrameOrientation"] = child_orientation
        self.p.changeConstraint(cid, maxForce=float(max_force), **kwargs)

    # -- camera -----------------------------------------------------------------------
    def camera(
        self,
        eye: Sequence[float],
        target: Sequence[float],
        width: int,
        height: int,
        fov: float = 60.0,
        near: float = 0.05,
        far: float = 5.0,
        up: Sequence[float] = (0, 0, 1),
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render RGB (uint8 HxWx3), metric depth (HxW, m) and segmentation (body ids, HxW).

        Uses the CPU tiny renderer, so it works headless. Segmentation holds body ids
        (background -1).
        """
        view = self.p.computeViewMatrix(eye, target, up)
        proj = self.p.computeProjectionMatrixFOV(fov, width / height, near, far)
        _, _, rgba, depth, seg = self.p.getCameraImage(
            width,
            height,
            view,
            proj,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]
        d = np.asarray(depth, dtype=np.float64).reshape(height, width)
        metric = far * near / (far - (far - near) * d)
        seg = np.asarray(seg, dtype=np.int64).reshape(height, width)
        body = np.where(seg < 0, -1, seg & 0xFFFFFF)
        return rgb, metric, body

    @staticmethod
    def euler(quaternion: Sequence[float]) -> np.ndarray:
        return np.asarray(pb.getEulerFromQuaternion(quaternion))

    @staticmethod
    def quaternion(euler: Sequence[float]) -> np.ndarray:
        return np.asarray(pb.getQuaternionFromEuler(euler))

    @staticmethod
    def rotation(quaternion: Sequence[float]) -> np.ndarray:
        return np.asarray(pb.getMatrixFromQuaternion(quaternion)).reshape(3, 3)

    @staticmethod
    def multiply(pos_a, orn_a, pos_b, orn_b) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = pb.multiplyTransforms(pos_a, orn_a, pos_b, orn_b)
        return np.asarray(pos), np.asarray(orn)

    @staticmethod
    def invert(pos, orn) -> tuple[np.ndarray, np.ndarray]:
        p, o = pb.invertTransform(pos, orn)
        return np.asarray(p), np.asarray(o)
