"""Batched forward kinematics of the robot (arm, hand, fingers, tactile-sensor frames).

The URDF is parsed with yourdfpy and turned into a pytorch-kinematics chain whose fixed
offsets are built in float64 from the parsed 4x4 origins: pytorch-kinematics' own URDF
reader turns every origin into float32 first, which costs ~1e-7 m / rad per joint. The chain
gives the frame and DOF order; FK itself is evaluated in numpy on the same tree
(:class:`_Tree`), within 4e-16 of pytorch-kinematics' torch FK and faster both batched
(1.5x) and for the online annotator's one configuration per step (~4x: torch's per-operation
overhead), with results that do not depend on the batch (``bench/bench_fk.py``).

pytorch-kinematics ignores ``<mimic>``: a mimicking joint is just another DOF of the
chain, so its value is filled in here from the joint it follows.
"""

from __future__ import annotations

import functools
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import yourdfpy
from pytorch_kinematics.chain import Chain
from pytorch_kinematics.frame import Frame, Joint, Link
from pytorch_kinematics.transforms import Transform3d

from tapvla_convert.errors import CalibrationError
from tapvla_convert.geometry.transforms import invert_transform

_DTYPE = torch.float64
_MOVABLE = ("revolute", "continuous", "prismatic")
_PK_TYPE = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic", "fixed": "fixed"}


@dataclass(frozen=True)
class _Tree:
    """The kinematic tree as arrays, frames in the chain's order (parents before children).

    FK is evaluated on these with numpy, not with pytorch-kinematics' torch ops: one online
    frame would pay torch's per-operation overhead (~1 ms a call); the numpy evaluation is
    element-wise per frame plus per-matrix products, so a batch and a single frame give the
    same numbers.
    """

    origin: np.ndarray  # (F, 4, 4) each frame's joint origin in its parent (identity at the root)
    axis: np.ndarray  # (F, 3) joint axis in the joint frame (unit; zeros for fixed joints)
    kind: np.ndarray  # (F,) 0 fixed, 1 revolute, 2 prismatic
    dof: np.ndarray  # (F,) column of the joint vector that drives the frame (0 for fixed ones)
    depths: tuple[tuple[np.ndarray, np.ndarray], ...]  # (frames, their parents) per depth >= 1


def _tree(urdf: yourdfpy.URDF, chain: Chain, dof_names: tuple[str, ...]) -> _Tree:
    names = [chain.idx_to_frame[i] for i in range(len(chain.idx_to_frame))]
    index = {name: i for i, name in enumerate(names)}
    joint_of = {j.child: j for j in urdf.robot.joints}
    n = len(names)
    origin = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    axis, kind, dof = np.zeros((n, 3)), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    parent, depth = np.full(n, -1), np.zeros(n, dtype=np.int64)
    for i, name in enumerate(names):
        joint = joint_of.get(name)
        if joint is None:
            continue  # the root
        parent[i] = index[joint.parent]
        depth[i] = depth[parent[i]] + 1  # parents come first in the chain's breadth-first order
        if joint.origin is not None:
            origin[i] = np.asarray(joint.origin, dtype=np.float64)
        if joint.type in _MOVABLE:
            a = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=np.float64)
            axis[i] = a / np.linalg.norm(a)
            kind[i] = 2 if joint.type == "prismatic" else 1
            dof[i] = dof_names.index(joint.name)
    depths = tuple((np.flatnonzero(depth == d), parent[depth == d]) for d in range(1, int(depth.max(initial=0)) + 1))
    return _Tree(origin, axis, kind, dof, depths)


def _tree_fk(tree: _Tree, th: np.ndarray) -> np.ndarray:
    """``(F, N, 4, 4)`` pose of every frame in the root frame for joint vectors ``th`` ``(N, n_dof)``."""
    n = th.shape[0]
    v = th[:, tree.dof] * (tree.kind > 0)  # (N, F): angle or travel of each frame's joint
    c, s = np.cos(v), np.sin(v)
    k = 1.0 - c
    x, y, z = tree.axis[:, 0], tree.axis[:, 1], tree.axis[:, 2]
    rev = (tree.kind == 1)[None, :]
    motion = np.zeros((n, tree.kind.size, 4, 4))
    # Rotation about the axis (Rodrigues) for revolute joints, identity otherwise.
    motion[..., 0, 0] = np.where(rev, c + x * x * k, 1.0)
    motion[..., 0, 1] = np.where(rev, x * y * k - z * s, 0.0)
    motion[..., 0, 2] = np.where(rev, x * z * k + y * s, 0.0)
    motion[..., 1, 0] = np.where(rev, y * x * k + z * s, 0.0)
    motion[..., 1, 1] = np.where(rev, c + y * y * k, 1.0)
    motion[..., 1, 2] = np.where(rev, y * z * k - x * s, 0.0)
    motion[..., 2, 0] = np.where(rev, z * x * k - y * s, 0.0)
    motion[..., 2, 1] = np.where(rev, z * y * k + x * s, 0.0)
    motion[..., 2, 2] = np.where(rev, c + z * z * k, 1.0)
    motion[..., 3, 3] = 1.0
    pris = (tree.kind == 2)[None, :]
    motion[..., :3, 3] = np.where(pris[..., None], tree.axis[None] * v[..., None], 0.0)
    local = tree.origin[None] @ motion  # (N, F, 4, 4)
    world = np.empty_like(local)
    world[:, 0] = local[:, 0]
    for frames, parents in tree.depths:
        world[:, frames] = world[:, parents] @ local[:, frames]
    return world.transpose(1, 0, 2, 3)


@dataclass(frozen=True)
class _Model:
    """What one URDF file gives: the parsed model, its root link and the float64 chain."""

    urdf: yourdfpy.URDF
    root: str
    chain: Chain
    dof_names: tuple[str, ...]  # the chain's DOF order (chain.get_joint_parameter_names())
    tree: _Tree  # the same tree as numpy arrays: what fk() evaluates


def _names(items: Sequence[str]) -> str:
    return ", ".join(sorted(items))


def _parse_urdf(path: Path) -> yourdfpy.URDF:
    """Read and parse ``path``; every failure becomes a CalibrationError naming the file."""
    if not path.is_file():
        raise CalibrationError(f"URDF {path} does not exist or is not a file; check the rig config's urdf path")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"URDF {path} cannot be read ({exc}); check its permissions and encoding") from exc
    try:
        ET.fromstring(text)  # strict syntax check: yourdfpy silently falls back to a lenient parser
    except ET.ParseError as exc:
        raise CalibrationError(f"URDF {path} is not well-formed XML ({exc}); fix the file") from exc
    try:
        # No scene graph or meshes: only the kinematic tree is needed.
        return yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False)
    except Exception as exc:  # yourdfpy raises assorted types for malformed elements
        raise CalibrationError(f"URDF {path} cannot be parsed as a robot description ({exc}); fix the file") from exc


def _root_link(urdf: yourdfpy.URDF, path: Path) -> str:
    """The single link that is no joint's child; the tree must be connected."""
    links = set(urdf.link_map)
    children: dict[str, str] = {}
    for joint in urdf.robot.joints:
        for role, link in (("parent", joint.parent), ("child", joint.child)):
            if link not in links:
                raise CalibrationError(
                    f"URDF {path}: joint '{joint.name}' names {role} link '{link}', which is not defined; "
                    f"links are: {_names(links)}"
                )
        if joint.child in children:
            raise CalibrationError(
                f"URDF {path}: link '{joint.child}' is the child of both '{children[joint.child]}' and "
                f"'{joint.name}'; a URDF must be a tree"
            )
        children[joint.child] = joint.name
    roots = sorted(links - set(children))
    if len(roots) != 1:
        raise CalibrationError(f"URDF {path} must have exactly one root link, found {roots or 'none (a cycle)'}")
    return roots[0]


def _frame(name: str, joint: yourdfpy.Joint | None) -> Frame:
    """A pytorch-kinematics frame for link ``name`` reached through ``joint`` (None at the root)."""
    frame = Frame(name)
    frame.link = Link(name)
    if joint is not None:
        origin = np.eye(4) if joint.origin is None else joint.origin
        offset = Transform3d(matrix=torch.as_tensor(origin, dtype=_DTYPE))
        axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=np.float64)
        limits = None
        if joint.limit is not None and joint.limit.lower is not None and joint.limit.upper is not None:
            limits = (float(joint.limit.lower), float(joint.limit.upper))
        frame.joint = Joint(joint.name, offset=offset, joint_type=_PK_TYPE[joint.type], axis=axis,
                            dtype=_DTYPE, limits=limits)
    return frame


def _build_chain(urdf: yourdfpy.URDF, root: str, path: Path) -> Chain:
    """The whole tree as one float64 chain (all links are frames, named as the links)."""
    by_parent: dict[str, list[yourdfpy.Joint]] = {}
    for joint in urdf.robot.joints:
        if joint.type not in _PK_TYPE:
            raise CalibrationError(
                f"URDF {path}: joint '{joint.name}' has type '{joint.type}'; only revolute, continuous, "
                "prismatic and fixed joints are supported"
            )
        by_parent.setdefault(joint.parent, []).append(joint)

    def grow(frame: Frame) -> Frame:
        frame.children = [grow(_frame(j.child, j)) for j in by_parent.get(frame.name, [])]
        return frame

    return Chain(grow(_frame(root, None)), dtype=_DTYPE)


@functools.lru_cache(maxsize=8)
def _load_model(path: str, mtime_ns: int, size: int) -> _Model:
    """Parse once per file version (mtime and size are part of the key so edits reload)."""
    file = Path(path)
    urdf = _parse_urdf(file)
    root = _root_link(urdf, file)
    chain = _build_chain(urdf, root, file)
    dof_names = tuple(chain.get_joint_parameter_names())
    return _Model(urdf, root, chain, dof_names, _tree(urdf, chain, dof_names))


def _model_for(path: Path) -> _Model:
    path = Path(path).expanduser().resolve()
    try:
        stat = os.stat(path)
    except OSError:
        return _load_model.__wrapped__(str(path), 0, 0)  # uncached: raises the not-found error
    return _load_model(str(path), stat.st_mtime_ns, stat.st_size)


class RobotKinematics:
    """Forward kinematics of a URDF robot for batches of arm configurations and gripper widths.

    ``arm_joints`` gives the column order of ``q``. The finger joint (if any) is set to
    ``finger_joint_per_width * gripper_width``; joints that mimic it follow. Every other
    movable joint is held at 0. Joint values are not clamped to the URDF limits.
    """

    def __init__(
        self,
        urdf_path: Path,
        arm_joints: Sequence[str],
        base_link: str = "panda_link0",
        finger_joint: str | None = "panda_finger_joint1",
        finger_joint_per_width: float = 0.5,
    ) -> None:
        self._path = Path(urdf_path)
        self._model = _model_for(self._path)
        self._arm_joints = tuple(arm_joints)
        self._base = base_link
        self._finger = finger_joint
        self._per_width = float(finger_joint_per_width)
        self._check_names()
        dof = self._model.dof_names
        self._arm_idx = np.array([dof.index(j) for j in self._arm_joints], dtype=np.int64)
        self._mimics = self._mimic_table()
        self._finger_links = frozenset(self._links_moved_by(self._finger_dofs()))

    # ----------------------------------------------------------------- checks
    def _check_names(self) -> None:
        urdf, path = self._model.urdf, self._path
        joints = urdf.joint_map
        movable = [name for name, j in joints.items() if j.type in _MOVABLE]
        if not self._arm_joints:
            raise CalibrationError(
                f"no arm joints given for URDF {path}; name them in the rig config (movable joints: {_names(movable)})"
            )
        if len(set(self._arm_joints)) != len(self._arm_joints):
            raise CalibrationError(f"arm joints for URDF {path} list a joint twice: {list(self._arm_joints)}")
        for name in self._arm_joints + ((self._finger,) if self._finger is not None else ()):
            if name not in joints:
                raise CalibrationError(f"URDF {path} has no joint '{name}'; its movable joints are: {_names(movable)}")
            joint = joints[name]
            if joint.type not in _MOVABLE:
                raise CalibrationError(
                    f"URDF {path}: joint '{name}' is {joint.type}, not revolute or prismatic; "
                    f"movable joints are: {_names(movable)}"
                )
            if joint.mimic is not None:
                raise CalibrationError(
                    f"URDF {path}: joint '{name}' mimics '{joint.mimic.joint}' and cannot be driven directly; "
                    f"name '{joint.mimic.joint}' instead"
                )
        if self._finger in self._arm_joints:
            raise CalibrationError(f"URDF {path}: joint '{self._finger}' is given both as an arm joint and as the finger joint")
        if self._base not in urdf.link_map:
            raise CalibrationError(
                f"URDF {path} has no link '{self._base}' to use as base; its links are: {_names(urdf.link_map)}"
            )

    def _mimic_table(self) -> list[tuple[int, int, float, float]]:
        """(dof, followed dof, multiplier, offset) for each mimic joint, masters before followers."""
        joints, dof = self._model.urdf.joint_map, self._model.dof_names
        pending = {name: joints[name].mimic for name in dof if joints[name].mimic is not None}
        table: list[tuple[int, int, float, float]] = []
        done = {name for name in dof if name not in pending}
        while pending:
            ready = [n for n, m in pending.items() if m.joint in done]
            if not ready:
                raise CalibrationError(
                    f"URDF {self._path}: mimic joints {_names(pending)} follow joints that are missing, fixed or mimic each other"
                )
            for name in ready:
                m = pending.pop(name)
                mult = 1.0 if m.multiplier is None else float(m.multiplier)
                off = 0.0 if m.offset is None else float(m.offset)
                table.append((dof.index(name), dof.index(m.joint), mult, off))
                done.add(name)
        return table

    def _finger_dofs(self) -> set[int]:
        if self._finger is None:
            return set()
        dofs = {self._model.dof_names.index(self._finger)}
        for follower, master, _, _ in self._mimics:  # table is ordered masters first
            if master in dofs:
                dofs.add(follower)
        return dofs

    def _links_moved_by(self, dofs: set[int]) -> set[str]:
        """Links whose pose depends on any of ``dofs`` (so on the gripper width)."""
        chain = self._model.chain
        frame_of_dof = {dof: f for f, dof in enumerate(chain.joint_indices.tolist()) if dof >= 0}
        moving = {frame_of_dof[d] for d in dofs}
        return {chain.idx_to_frame[f] for f, anc in enumerate(chain.parents_indices) if moving & set(anc.tolist())}

    # ------------------------------------------------------------- properties
    @property
    def urdf_path(self) -> Path:
        return self._path

    @property
    def arm_joints(self) -> list[str]:
        return list(self._arm_joints)

    @property
    def link_names(self) -> list[str]:
        """Every link of the URDF, in the chain's (breadth-first) order."""
        chain = self._model.chain
        return [chain.idx_to_frame[i] for i in range(len(chain.idx_to_frame))]

    @property
    def width_dependent_links(self) -> list[str]:
        """Links that move with the gripper width (fingers and what is mounted on them)."""
        return [name for name in self.link_names if name in self._finger_links]

    @property
    def joint_limits(self) -> np.ndarray:
        """(n_arm, 2) lower, upper of the arm joints from the URDF (+-inf where absent)."""
        joints = self._model.urdf.joint_map
        out = np.empty((len(self._arm_joints), 2))
        for row, name in enumerate(self._arm_joints):
            limit = joints[name].limit
            lower = None if limit is None else limit.lower
            upper = None if limit is None else limit.upper
            out[row] = (-np.inf if lower is None else lower, np.inf if upper is None else upper)
        return out

    # -------------------------------------------------------------------- FK
    def _joint_vector(self, q: np.ndarray, width: np.ndarray | None) -> np.ndarray:
        """(N, n_dof) chain input from arm values, width and the mimic rules."""
        th = np.zeros((q.shape[0], len(self._model.dof_names)))
        th[:, self._arm_idx] = q
        if width is not None and self._finger is not None:
            th[:, self._model.dof_names.index(self._finger)] = width * self._per_width
        for follower, master, mult, off in self._mimics:
            th[:, follower] = th[:, master] * mult + off
        return th

    def _requested(self, links: Sequence[str] | None, has_width: bool) -> list[str]:
        if links is None:
            # Without a width, finger-borne frames are unknown: leave them out rather than guess.
            return [n for n in self.link_names if has_width or n not in self._finger_links]
        known = set(self.link_names)
        missing = [name for name in links if name not in known]
        if missing:
            raise CalibrationError(f"URDF {self._path} has no link(s) {missing}; its links are: {_names(known)}")
        if not has_width:
            needs = [name for name in links if name in self._finger_links]
            if needs:
                raise ValueError(f"links {needs} move with the gripper; pass gripper_width")
        return list(links)

    def fk(
        self,
        q: np.ndarray,
        gripper_width: np.ndarray | float | None = None,
        links: Sequence[str] | None = None,
    ) -> dict[str, np.ndarray]:
        """``{link: (N, 4, 4) float64 T_base_link}`` for arm values ``q`` (N, n_arm) or (n_arm,).

        ``gripper_width`` is a scalar or (N,) in metres. Without it, ``links=None`` gives
        every link that does not move with the gripper, and asking for one that does
        raises ValueError. A 1-D ``q`` is one configuration (N = 1).
        """
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 1:
            q = q[None, :]
        if q.ndim != 2 or q.shape[1] != len(self._arm_joints):
            n_arm = len(self._arm_joints)
            raise ValueError(f"q must have shape (N, {n_arm}) for joints {list(self._arm_joints)}, got {q.shape}")
        width = None
        if gripper_width is not None:
            if self._finger is None:
                raise ValueError("gripper_width given but this RobotKinematics has no finger joint")
            width = np.ascontiguousarray(np.broadcast_to(np.asarray(gripper_width, dtype=np.float64), (q.shape[0],)))
        names = self._requested(links, width is not None)

        chain = self._model.chain
        T = _tree_fk(self._model.tree, self._joint_vector(np.ascontiguousarray(q), width))
        out = T[[chain.frame_to_idx[n] for n in names]]
        if self._base != self._model.root:
            out = invert_transform(T[chain.frame_to_idx[self._base]])[None] @ out
        return {name: out[i] for i, name in enumerate(names)}


def load_kinematics(
    urdf_path: Path,
    arm_joints: Sequence[str] = tuple(f"panda_joint{i}" for i in range(1, 8)),
    base_link: str = "panda_link0",
    finger_joint: str | None = "panda_finger_joint1",
    finger_joint_per_width: float = 0.5,
) -> RobotKinematics:
    """A RobotKinematics with the Franka Panda defaults (the parsed chain is cached per file)."""
    return RobotKinematics(urdf_path, arm_joints, base_link, finger_joint, finger_joint_per_width)
