"""Batched (numpy) kinematics of a serial chain of revolute and prismatic joints, read off a planning plant.

For scoring many particles at once, Drake's one-configuration-at-a-time calls are too slow from Python;
a robot that is a serial chain (the Panda's 7 revolute joints; TIAGo's base x, y, yaw, torso lift and 7 arm
joints) has forward kinematics, the TCP Jacobian and damped-least-squares IK that vectorise over any batch of
configurations. Every fixed transform comes from the plant (joint frames, the welds between consecutive
joints, the TCP offset, the held finger opening), so these functions agree with Drake's (tested to 1e-9).

Shapes, for a chain of n joints: ``q`` (N,n); poses are homogeneous (N,4,4) arrays; ``X_WL`` (N,n+1,4,4) are
the chain's links 0..n (link 0 the parent body of the first joint, welded to the world; link i the child body
of joint i). The Panda: n = 7, ``X_WL`` (N,8,4,4).
"""

from __future__ import annotations

import dataclasses as dc
import functools

import numpy as np
from pydrake.math import RigidTransform


def _h(X: RigidTransform) -> np.ndarray:
    return X.GetAsMatrix4()


def _rot_z(q: np.ndarray) -> np.ndarray:
    """(N,) angles -> (N,4,4) rotations about z."""
    c, s = np.cos(q), np.sin(q)
    out = np.zeros(q.shape + (4, 4))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = out[..., 3, 3] = 1.0
    return out


def rotation_log(R: np.ndarray) -> np.ndarray:
    """(…,3,3) rotations -> (…,3) rotation vectors (axis · angle), robust near 0 and pi."""
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.sin(angle)
    small = sin < 1e-6
    scale = np.where(small, 0.5, angle / (2.0 * np.where(small, 1.0, sin)))
    out = v * scale[..., None]
    # Near pi: axis from the diagonal.
    near_pi = small & (cos < 0)
    if np.any(near_pi):
        Rp = R[near_pi]
        d = np.clip((np.diagonal(Rp, axis1=-2, axis2=-1) + 1.0) / 2.0, 0.0, None)
        axis = np.sqrt(d)
        k = np.argmax(d, axis=-1)
        sgn = np.sign(np.take_along_axis((Rp + np.swapaxes(Rp, -1, -2)) / 2.0, k[:, None, None], axis=-2)[:, 0, :])
        sgn[sgn == 0] = 1.0
        axis = axis * sgn
        out[near_pi] = axis / np.linalg.norm(axis, axis=-1, keepdims=True) * np.pi
    return out


def _rot_axis(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(N,) angles -> (N,4,4) rotations about a unit axis (Rodrigues)."""
    c, s = np.cos(q), np.sin(q)
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    out = np.zeros(q.shape + (4, 4))
    out[..., :3, :3] = np.eye(3) + s[..., None, None] * K + (1.0 - c)[..., None, None] * (K @ K)
    out[..., 3, 3] = 1.0
    return out


def _translate(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(N,) displacements -> (N,4,4) translations along a unit axis."""
    out = np.zeros(q.shape + (4, 4))
    out[..., 0, 0] = out[..., 1, 1] = out[..., 2, 2] = out[..., 3, 3] = 1.0
    out[..., :3, 3] = q[..., None] * axis
    return out


@dc.dataclass
class BatchedKinematics:
    """A serial chain: world <- link0 <- joint1..n -> link n -> TCP E (fingers and other joints held).

    Joint i moves link i relative to link i-1: ``X_{L(i-1) L(i)} = X_PJ[i] · M_i(q_i) · X_JC[i]`` with M_i a
    rotation about (revolute) or a translation along (prismatic) the unit ``axes[i]`` of the joint's frame.
    For a chain of revolute joints about z whose child frames are the child bodies (the Panda), ``axes``,
    ``prismatic`` and ``X_JC`` are None and the original fast path is used.
    """

    X_WL0: np.ndarray  # (4,4)
    X_PJ: np.ndarray  # (n,4,4) joint i's frame on its parent, in link i-1 (through any welds between them)
    X_L7E: np.ndarray  # (4,4) E in the last link (the Panda's link 7; the name is kept for its callers)
    lower: np.ndarray  # (n,)
    upper: np.ndarray  # (n,)
    #: Fixed pose of each geometry-carrying body b in the chain link it rides on: link index and X_Lb (4,4).
    body_link: dict
    body_X_L: dict
    axes: np.ndarray | None = None  # (n,3) unit joint axes in the joint frames; None: all z
    prismatic: np.ndarray | None = None  # (n,) bool; None: all revolute
    X_JC: np.ndarray | None = None  # (n,4,4) child link in the joint's child frame; None: identity
    joint_names: tuple = ()
    #: ik_dls weights of the robot's joints (None: unweighted), which its callers pass on (TIAGo's base
    #: should move only where the arm cannot reach: :func:`h2a_drake.robots.kinds.ik_joint_weights`).
    joint_weights: np.ndarray | None = None

    @property
    def num_joints(self) -> int:
        return len(self.X_PJ)

    @classmethod
    def from_plant(cls, plant, arm_instance, arm_joint_names, ee_frame, q_template: np.ndarray,
                   extra_bodies=()) -> "BatchedKinematics":
        """The chain of the named joints of ``arm_instance`` (one ModelInstanceIndex, a sequence of one per
        joint, or None to look the names up across the plant); see :meth:`from_joints`."""
        if arm_instance is None:
            joints = [plant.GetJointByName(n) for n in arm_joint_names]
        elif isinstance(arm_instance, (list, tuple)):
            joints = [plant.GetJointByName(n, m) for n, m in zip(arm_joint_names, arm_instance, strict=True)]
        else:
            joints = [plant.GetJointByName(n, arm_instance) for n in arm_joint_names]
        return cls.from_joints(plant, joints, ee_frame, q_template, extra_bodies)

    @classmethod
    def from_joints(cls, plant, joints, ee_frame, q_template: np.ndarray, extra_bodies=()) -> "BatchedKinematics":
        """Reads the chain of ``joints`` (in order, base to tip) off a finalized plant at ``q_template``.

        Each joint must be single-DoF revolute or prismatic; the parent body of joint 1 must be welded to
        the world, and the parent body of joint i+1 welded to (or equal to) the child body of joint i.
        Positions not in the chain (fingers, other joints) are held at ``q_template``. Each of
        ``extra_bodies`` rides on its nearest chain ancestor (the chain links are included automatically).

        Raises:
            ValueError: the joints do not form such a chain.
        """
        ctx = plant.CreateDefaultContext()
        plant.SetPositions(ctx, q_template)
        joints = list(joints)
        for j in joints:
            if j.type_name() not in ("revolute", "prismatic"):
                raise ValueError(f"{j.name()}: expected a revolute or prismatic joint, got {j.type_name()}")
        link0 = joints[0].parent_body()
        links = [link0] + [j.child_body() for j in joints]
        world = plant.world_body().index()
        if link0.index() != world and world not in {b.index() for b in plant.GetBodiesWeldedTo(link0)}:
            raise ValueError(f"{joints[0].name()}: its parent body {link0.name()} is not welded to the world")
        X_PJ, axes, prismatic, X_JC = [], [], [], []
        for i, j in enumerate(joints):
            prev, parent = links[i], j.parent_body()
            if parent.index() == prev.index():
                X_PJ.append(_h(j.frame_on_parent().GetFixedPoseInBodyFrame()))
            elif parent.index() in {b.index() for b in plant.GetBodiesWeldedTo(prev)}:
                X_PJ.append(_h(plant.CalcRelativeTransform(ctx, prev.body_frame(), j.frame_on_parent())))
            else:
                raise ValueError(f"{j.name()}: its parent body {parent.name()} is not welded to {prev.name()}")
            axis = np.asarray(j.revolute_axis() if j.type_name() == "revolute" else j.translation_axis(), float)
            axes.append(axis / np.linalg.norm(axis))
            prismatic.append(j.type_name() == "prismatic")
            X_JC.append(np.linalg.inv(_h(j.frame_on_child().GetFixedPoseInBodyFrame())))
        axes, prismatic, X_JC = np.array(axes), np.array(prismatic), np.array(X_JC)
        n = len(joints)
        X_WL0 = _h(plant.EvalBodyPoseInWorld(ctx, link0))
        X_L7E = _h(plant.CalcRelativeTransform(ctx, links[-1].body_frame(), ee_frame))
        body_link, body_X_L = {}, {}
        for i, L in enumerate(links):
            body_link[L.name()] = i
            body_X_L[L.name()] = np.eye(4)
        chain_index = {L.index(): i for i, L in enumerate(links)}
        inboard = {}
        for k in plant.GetJointIndices():
            joint = plant.get_joint(k)
            inboard[joint.child_body().index()] = joint.parent_body().index()
        for b in extra_bodies:
            k = b.index()
            while k not in chain_index:
                if k not in inboard:
                    raise ValueError(f"body {b.name()} is not outboard of the chain's first link")
                k = inboard[k]
            i = chain_index[k]
            body_link[b.name()] = i
            body_X_L[b.name()] = _h(plant.CalcRelativeTransform(ctx, links[i].body_frame(), b.body_frame()))
        lower = np.array([j.position_lower_limits()[0] for j in joints])
        upper = np.array([j.position_upper_limits()[0] for j in joints])
        names = tuple(j.name() for j in joints)
        if not prismatic.any() and np.all(axes == [0.0, 0.0, 1.0]) and np.all(X_JC == np.eye(4)):
            return cls(X_WL0, np.array(X_PJ), X_L7E, lower, upper, body_link, body_X_L, joint_names=names)
        return cls(X_WL0, np.array(X_PJ), X_L7E, lower, upper, body_link, body_X_L, axes, prismatic, X_JC, names)

    @functools.cached_property
    def _joint_kinds(self) -> tuple:
        """Per joint: (kind "prismatic" | "z" | "axis", whether X_JC is the identity), read once."""
        return tuple(("prismatic" if self.prismatic[i] else "z" if np.array_equal(self.axes[i], [0.0, 0.0, 1.0])
                      else "axis", bool(np.array_equal(self.X_JC[i], np.eye(4)))) for i in range(self.num_joints))

    def _motion(self, i: int, qi: np.ndarray) -> np.ndarray:
        if self.axes is None:
            return _rot_z(qi)
        kind, identity = self._joint_kinds[i]
        if kind == "prismatic":
            M = _translate(qi, self.axes[i])
        elif kind == "z":
            M = _rot_z(qi)
        else:
            M = _rot_axis(qi, self.axes[i])
        return M if identity else M @ self.X_JC[i]

    def link_poses(self, q: np.ndarray) -> np.ndarray:
        """(N,n) -> (N,n+1,4,4) world poses of links 0..n."""
        q = np.atleast_2d(np.asarray(q, float))
        n = len(q)
        m = self.num_joints
        out = np.empty((n, m + 1, 4, 4))
        X = np.broadcast_to(self.X_WL0, (n, 4, 4))
        out[:, 0] = X
        for i in range(m):
            X = X @ self.X_PJ[i] @ self._motion(i, q[:, i])
            out[:, i + 1] = X
        return out

    def tcp_pose(self, q: np.ndarray, X_WL: np.ndarray | None = None) -> np.ndarray:
        """(N,n) -> (N,4,4) X_WE."""
        X_WL = self.link_poses(q) if X_WL is None else X_WL
        return X_WL[:, -1] @ self.X_L7E

    @functools.cached_property
    def _X_CJ(self) -> np.ndarray:
        """(n,4,4) the joint frames in their child links' frames (X_JC⁻¹), computed once."""
        return np.linalg.inv(self.X_JC)

    def tcp_jacobian(self, q: np.ndarray, X_WL: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(X_WE (N,4,4), J (N,6,n)): rows 0-2 angular, 3-5 translational velocity of E's origin, in W."""
        X_WL = self.link_poses(q) if X_WL is None else X_WL
        X_WE = X_WL[:, -1] @ self.X_L7E
        pe = X_WE[:, None, :3, 3]
        if self.axes is None:
            z = X_WL[:, 1:, :3, 2]  # joint i axis = z of link i (child frame at the joint)
            p = X_WL[:, 1:, :3, 3]
            J = np.concatenate([z, np.cross(z, pe - p)], axis=-1)  # (N,n,6)
            return X_WE, np.swapaxes(J, 1, 2)
        X_WJ = X_WL[:, 1:] @ self._X_CJ[None]  # joint child frames (N,n,4,4)
        a = (X_WJ[..., :3, :3] @ self.axes[:, :, None])[..., 0]  # axes in W (N,n,3); matmul: 10x einsum here
        p = X_WJ[..., :3, 3]
        rev = ~self.prismatic[None, :, None]
        J = np.concatenate([np.where(rev, a, 0.0), np.where(rev, np.cross(a, pe - p), a)], axis=-1)
        return X_WE, np.swapaxes(J, 1, 2)

    def body_poses(self, q: np.ndarray, names, X_WL: np.ndarray | None = None) -> np.ndarray:
        """(N,len(names),4,4) world poses of the named bodies."""
        X_WL = self.link_poses(q) if X_WL is None else X_WL
        idx = [self.body_link[n] for n in names]
        X_L = np.array([self.body_X_L[n] for n in names])
        return X_WL[:, idx] @ X_L[None]


def pose_error(X_WE: np.ndarray, X_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(6-vector error [rot; pos] in W, residual = |dp| + 0.1 m · angle) for (N,4,4) poses."""
    dp = X_target[:, :3, 3] - X_WE[:, :3, 3]
    dR = X_target[:, :3, :3] @ np.swapaxes(X_WE[:, :3, :3], 1, 2)
    w = rotation_log(dR)
    return np.concatenate([w, dp], axis=1), np.linalg.norm(dp, axis=1) + 0.1 * np.linalg.norm(w, axis=1)


def ik_dls(kin: BatchedKinematics, X_target: np.ndarray, q0: np.ndarray, *, iterations: int = 60,
           damping: float = 0.05, max_step: float = 0.3, tol: float = 1e-4,
           limit_margin: float = 1e-3, joint_weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Damped-least-squares IK for a batch of TCP targets, within joint limits.

    Args:
        X_target: (N,4,4) desired X_WE; q0: (N,n) seeds.
        joint_weights: optional (n,) positive weights of a weighted least-norm step (a joint of weight w
            moves like one of weight 1 whose Jacobian column is scaled by 1/sqrt(w)): > 1 makes a joint move
            less, e.g. a mobile base that should only move when the arm cannot reach. None: unweighted.
    Returns:
        (q (N,n), residual (N,)) with residual = position error (m) + 0.1 m · rotation error (rad).
    """
    q = np.clip(np.array(q0, float, copy=True), kin.lower + limit_margin, kin.upper - limit_margin)
    lam2 = damping ** 2
    eye6 = np.eye(6)
    # Rotation error weighted like the residual (0.1 m per rad), so both parts matter comparably.
    W = np.array([0.3, 0.3, 0.3, 1.0, 1.0, 1.0])
    res = None
    inv_w = None
    if joint_weights is not None:
        w = np.broadcast_to(np.asarray(joint_weights, float), q.shape[1:])
        if not np.all(np.isfinite(w) & (w > 0)):
            raise ValueError("ik_dls: joint_weights must be finite and > 0")
        inv_w = 1.0 / w
    # Only the rows not yet within tol iterate (each row's update depends on that row alone, so the result
    # is the same as iterating all of them: the converged ones would not move).
    rows = np.arange(len(q))
    lo, hi = kin.lower + limit_margin, kin.upper - limit_margin
    for _ in range(iterations):
        X_WE, J = kin.tcp_jacobian(q[rows])
        e, res = pose_error(X_WE, X_target[rows])
        active = res > tol
        if not active.any():
            break
        rows, J, e = rows[active], J[active], e[active]
        Jw = J * W[None, :, None]
        ew = e * W[None, :]
        JwT = np.swapaxes(Jw, 1, 2)
        if inv_w is None:
            A = Jw @ JwT + lam2 * eye6
            dq = (JwT @ np.linalg.solve(A, ew[..., None]))[..., 0]
        else:
            A = (Jw * inv_w) @ JwT + lam2 * eye6
            dq = inv_w * (JwT @ np.linalg.solve(A, ew[..., None]))[..., 0]
        norm = np.abs(dq).max(axis=1, keepdims=True)
        dq *= np.minimum(1.0, max_step / np.maximum(norm, 1e-12))
        q[rows] = np.clip(q[rows] + dq, lo, hi)
    X_WE = kin.tcp_pose(q)
    _, res = pose_error(X_WE, X_target)
    return q, res
