"""Scene building: the UR5e model plus a table, a light and the inspected-surface body.

The model is compiled once per environment; each episode only edits it: the mocap body
``surface`` is moved, the geom of the drawn kind is shown (geom group 0, colliding) and the
others hidden (group 5, which the depth camera does not draw, and no collisions), and the
height field is refilled (then re-uploaded to the renderer's GL context).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core import constants as C
from inspect_env.core.frames import matrix_to_quat, rotvec_to_matrix
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.robot.model import default_model_path
from inspect_env.scene.surfaces import (
    HFIELD_HALF_EXTENT_M,
    HFIELD_N,
    PLANE_HALF_EXTENT_M,
    Surface,
    hfield_grid,
    surface_kind,
)
from inspect_env.sensing.camera import fovy_deg, set_depth_clip

F = NDArray[np.float64]
SURFACE_GEOMS = {  # SurfaceKind.geom -> the MJCF geom that draws it
    "plane": "surface_plane",
    "cylinder": "surface_cylinder",
    "sphere": "surface_sphere",
    "hfield": "surface_hfield",
}
HFIELD_NAME = "surface_hfield"
PART_GEOM_PREFIX = "surface_part:"  # + the rest of the part kind's name: see part_geom
VISIBLE_GROUP, HIDDEN_GROUP = 0, 5
TABLE_TOP_Z_M = 0.0


def build_model(
    intrinsics: Intrinsics, model_path: str | Path | None = None, parts: Sequence[Any] = ()
) -> mujoco.MjModel:
    """Compile UR5e + table + surface body, with the D405 camera matched to ``intrinsics``;
    each of ``parts`` (``scene.part_surface.PartKind``) adds a mesh geom to the surface body
    (:func:`add_part_geoms`)."""
    spec = mujoco.MjSpec.from_file(str(model_path or default_model_path()))
    spec.visual.global_.offwidth = max(640, intrinsics.width)
    spec.visual.global_.offheight = max(480, intrinsics.height)
    spec.camera(C.CAMERA_NAME).fovy = fovy_deg(intrinsics)
    spec.worldbody.add_light(pos=[0, 0.5, 2.0], dir=[0, 0, -1], castshadow=False)
    spec.worldbody.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[1.5, 1.5, 0.1],
        pos=[0, 0, TABLE_TOP_Z_M - 0.002],
        rgba=[0.55, 0.5, 0.45, 1],
        contype=0,
        conaffinity=0,
    )
    hfield = spec.add_hfield()
    hfield.name, hfield.nrow, hfield.ncol = HFIELD_NAME, HFIELD_N, HFIELD_N
    hfield.size = [HFIELD_HALF_EXTENT_M, HFIELD_HALF_EXTENT_M, 0.01, 0.005]
    hfield.userdata = [0.0] * (HFIELD_N * HFIELD_N)
    body = spec.worldbody.add_body(name=C.SURFACE_BODY, mocap=True, pos=[0, 0.6, 0.15])
    rgba = [0.75, 0.78, 0.82, 1]
    body.add_geom(
        name=SURFACE_GEOMS["plane"],
        type=mujoco.mjtGeom.mjGEOM_BOX,
        rgba=rgba,
        size=[PLANE_HALF_EXTENT_M, PLANE_HALF_EXTENT_M, 0.01],
        pos=[0, 0, -0.01],
    )
    body.add_geom(
        name=SURFACE_GEOMS["cylinder"],
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.1, 0.25, 0],
        quat=[np.sqrt(0.5), np.sqrt(0.5), 0, 0],
        rgba=rgba,
    )
    body.add_geom(
        name=SURFACE_GEOMS["sphere"], type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.1, 0, 0], rgba=rgba
    )
    hgeom = body.add_geom(
        name=SURFACE_GEOMS["hfield"], type=mujoco.mjtGeom.mjGEOM_HFIELD, rgba=rgba
    )
    hgeom.hfieldname = HFIELD_NAME
    add_part_geoms(spec, body, parts)
    model = spec.compile()
    set_depth_clip(model)
    for name in SURFACE_GEOMS.values():  # their pose is edited per episode: no frame shortcut
        model.geom_sameframe[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)] = 0
    for kind in parts:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, part_geom(kind))
        model.geom_sameframe[gid] = 0
    # The camera site gets a per-episode mount error; compiled with identity rotation it would
    # take the body's rotation and ignore an edited site_quat (the MuJoCo camera would not).
    model.site_sameframe[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, C.SITE_CAMERA)] = 0
    return model


def part_geom(kind: Any) -> str:
    """The MJCF geom name that draws part kind ``kind``."""
    return f"surface_{kind.name}"  # kind names start with "part:"


def add_part_geoms(spec: mujoco.MjSpec, body: Any, parts: Sequence[Any]) -> None:
    """One mesh asset and geom per part in the surface body, hidden until an episode shows it.

    The geom never collides in MuJoCo (``contype = conaffinity = 0``): MuJoCo would collide the
    mesh's convex hull, which is wrong for a concave part; the arm's clearance to the real
    triangles is tested instead (:mod:`inspect_env.scene.part_contact`). Ray casts and the
    renderer use the triangles themselves. Shell inertia: open meshes have no volume.
    """
    for kind in parts:
        part = kind.part
        mesh = spec.add_mesh()
        mesh.name = f"mesh_{kind.name}"
        mesh.uservert = part.vertices.astype(np.float32).ravel().tolist()
        mesh.userface = part.faces.ravel().tolist()
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        mesh.maxhullvert = 16  # the hull is never collided with: keep its build cheap
        body.add_geom(
            name=part_geom(kind),
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=mesh.name,
            rgba=[0.75, 0.78, 0.82, 1],
            group=HIDDEN_GROUP,
            contype=0,
            conaffinity=0,
        )


def _set_bounds(model: mujoco.MjModel, gid: int, center: list[float], half: list[float]) -> None:
    """Refresh a geom's bounding box and sphere after a size change (used by rays, collisions)."""
    model.geom_aabb[gid] = [*center, *half]
    model.geom_rbound[gid] = float(np.linalg.norm(np.abs(center) + np.asarray(half)))


@dataclass(frozen=True)
class SceneIndex:
    """Ids of the scene's surface elements in one compiled model."""

    geoms: dict[str, int]
    mocap_id: int
    hfield_id: int

    @classmethod
    def of(cls, model: mujoco.MjModel) -> SceneIndex:
        geoms = {
            k: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, v)
            for k, v in SURFACE_GEOMS.items()
        }
        for gid in range(model.ngeom):  # the parts' geoms, keyed by their kind's name
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid) or ""
            if name.startswith(PART_GEOM_PREFIX):
                geoms[name.removeprefix("surface_")] = gid
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, C.SURFACE_BODY)
        hf = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, HFIELD_NAME)
        return cls(geoms=geoms, mocap_id=int(model.body_mocapid[body]), hfield_id=hf)


def apply_surface(model: mujoco.MjModel, scene: SceneIndex, surface: Surface) -> bool:
    """Show the geom of ``surface.kind`` with its shape; return True if the hfield changed.
    A part's geom is keyed by its kind's name and never collides (``add_part_geoms``)."""
    active = surface.kind if surface.kind in scene.geoms else surface_kind(surface.kind).geom
    for key, gid in scene.geoms.items():
        on = key == active
        collides = on and key in SURFACE_GEOMS
        model.geom_group[gid] = VISIBLE_GROUP if on else HIDDEN_GROUP
        model.geom_contype[gid] = 1 if collides else 0
        model.geom_conaffinity[gid] = 1 if collides else 0
    r = surface.params.get("radius", 0.1)
    if active == "cylinder":
        gid = scene.geoms["cylinder"]
        model.geom_size[gid, :2] = [r, 0.25]
        model.geom_pos[gid] = [0, 0, -r]
        _set_bounds(model, gid, [0, 0, 0], [r, r, 0.25])
    elif active == "sphere":
        gid = scene.geoms["sphere"]
        model.geom_size[gid, 0] = r
        model.geom_pos[gid] = [0, 0, -r]
        _set_bounds(model, gid, [0, 0, 0], [r, r, r])
    elif active == "hfield":
        z_min, z_range, data01 = hfield_grid(surface, HFIELD_N, HFIELD_HALF_EXTENT_M)
        hf = scene.hfield_id
        model.hfield_size[hf] = [HFIELD_HALF_EXTENT_M, HFIELD_HALF_EXTENT_M, z_range, 0.005]
        model.hfield_data[model.hfield_adr[hf] : model.hfield_adr[hf] + HFIELD_N * HFIELD_N] = (
            data01
        )
        gid = scene.geoms["hfield"]
        model.geom_pos[gid] = [0, 0, z_min]
        base = 0.005
        _set_bounds(
            model,
            gid,
            [0, 0, (z_range - base) / 2],
            [HFIELD_HALF_EXTENT_M, HFIELD_HALF_EXTENT_M, (z_range + base) / 2],
        )
        return True
    return False


def surface_rotation(surface: Surface) -> F:
    """``R_world_surface``: the tilt composed with the kind's yaw about the local normal."""
    yaw = surface.params.get("yaw", 0.0)
    return rotvec_to_matrix(surface.tilt_rotvec) @ rotvec_to_matrix([0.0, 0.0, yaw])


def place_surface(
    data: mujoco.MjData, scene: SceneIndex, R_world_surface: F, p_world_surface: F
) -> None:
    """Move the surface mocap body (takes effect at the next kinematics pass)."""
    data.mocap_pos[scene.mocap_id] = p_world_surface
    data.mocap_quat[scene.mocap_id] = matrix_to_quat(R_world_surface)
