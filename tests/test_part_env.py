"""A part in the env: gym.make(part=...), its start sampler, the concave-correct contact test,
the depth render of the mesh, and the error recomputed from the mesh and the recorded pose."""

from __future__ import annotations

import csv
import json
import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from part_meshes import box, sphere, write_mesh

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.core.errors import ConfigError, ModelError
from inspect_env.core.frames import quat_to_matrix
from inspect_env.scene.part import load_part


@pytest.fixture(scope="module")
def ball_mm(tmp_path_factory):
    """A 240 mm ball in millimetres (as a CAD export would be)."""
    v, f = sphere(120.0, 0.05)
    return write_mesh(tmp_path_factory.mktemp("ball") / "ball.stl", v, f)


def bowl(radius_m: float, chord_m: float):
    """An open hemispherical bowl (opening up, rim at z = 0): a concave part."""
    v, f = sphere(radius_m, chord_m)
    keep = np.all(v[f][:, :, 2] <= 1e-9, axis=1)
    f = f[keep][:, ::-1]  # the inside is the face that looks up
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used], remap[f]


def test_lite_env_on_a_part_resets_and_steps(ball_mm):
    env = gym.make("InspectSurfaceLite-v1", part=str(ball_mm), part_units="mm")
    obs, info = env.reset(seed=3)
    assert info["surface_kind"].startswith("part:ball@")
    assert info["part"]["units"] == "mm" and info["part"]["path"].endswith("ball.stl")
    assert len(info["T_world_part"]["q_wxyz"]) == 4
    assert set(info["start_rejections"]) <= {
        "facing", "workspace", "occluded", "edge", "ik", "singular", "contact"
    }  # fmt: skip
    assert info["in_view"] and 5.0 <= info["error_deg"] <= 45.5  # mount error on top
    assert info["standoff_m"] == pytest.approx(0.3, abs=0.01)
    for _ in range(5):
        obs, _, terminated, _, info = env.step(np.zeros(6))
        assert not terminated and not info["collision"]
    env.close()


def test_parts_are_drawn_one_per_episode_and_reproducibly(ball_mm, tmp_path):
    cube_m = write_mesh(tmp_path / "cube_m.stl", *box((0.12, 0.12, 0.12)))
    with pytest.raises(ModelError, match="try --part-units m"):  # 0.24 mm read as mm
        gym.make("InspectSurfaceLite-v1", part=[str(ball_mm), str(cube_m)], part_units="mm")
    cube = write_mesh(tmp_path / "cube.stl", *box((120.0, 120.0, 120.0)))
    env = gym.make("InspectSurfaceLite-v1", part=[str(ball_mm), str(cube), str(cube)],
                   part_units="mm")  # fmt: skip
    assert len(env.unwrapped.part_kinds) == 2  # the same file twice is one part
    kinds = [env.reset(seed=s)[1]["surface_kind"].split("@")[0] for s in range(8)]
    assert set(kinds) == {"part:ball", "part:cube"}
    a = env.reset(seed=5)[1]["T_world_part"]
    assert env.reset(seed=5)[1]["T_world_part"] == a
    env.close()


def test_a_part_with_no_valid_start_names_the_refusals(tmp_path):
    tiny = write_mesh(tmp_path / "tiny.stl", *box((0.008, 0.008, 0.008)))
    env = gym.make("InspectSurfaceLite-v1", part=str(tiny))
    with pytest.raises(ModelError, match=r"no valid start pose on tiny.stl .*edge \d+"):
        env.reset(seed=0)
    env.close()


def test_bad_part_options_are_refused():
    with pytest.raises(ConfigError, match="part_units"):
        gym.make("InspectSurfaceLite-v1", part="x.stl", part_units="cm")
    with pytest.raises(ConfigError, match="part_scale"):
        gym.make("InspectSurfaceLite-v1", part="x.stl", part_scale=-1)
    with pytest.raises(ModelError, match="not found"):
        gym.make("InspectSurfaceLite-v1", part="/nonexistent/x.stl")


def test_contact_is_tested_against_the_triangles_not_the_hull(tmp_path):
    """A camera in a bowl (inside its convex hull, clear of the shell) touches nothing; the
    hull MuJoCo would collide says it does. The shell through the camera is a contact."""
    v, f = bowl(0.2, 2e-4)
    path = write_mesh(tmp_path / "bowl.stl", v, f)
    env = gym.make("InspectSurfaceLite-v1", part=str(path)).unwrapped
    env.reset(seed=0)
    gid = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "d405_housing")
    housing = env.data.geom_xpos[gid].copy()
    mocap = env.scene.mocap_id
    env.data.mocap_quat[mocap] = [1, 0, 0, 0]
    env.data.mocap_pos[mocap] = housing + [0, 0, 0.05]  # rim 5 cm above the camera
    mujoco.mj_forward(env.model, env.data)
    clearance = env._clearance.clearance_m(env.data, env._active_part.geometry)
    assert 0.0 < clearance < 0.2 and not env._contact_with_surface()
    env.data.mocap_pos[mocap] = housing + [0, 0, 0.2]  # the shell's lowest point at the camera
    mujoco.mj_forward(env.model, env.data)
    assert env._contact_with_surface()
    env.close()


def test_mujoco_would_collide_the_bowls_hull(tmp_path):
    """Why the part's geom never collides in MuJoCo: a box inside the bowl, clear of its shell,
    is a contact with the bowl's convex hull."""
    v, f = bowl(0.2, 2e-4)
    spec = mujoco.MjSpec()
    mesh = spec.add_mesh()
    mesh.name, mesh.uservert, mesh.userface = "bowl", v.ravel().tolist(), f.ravel().tolist()
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    spec.worldbody.add_body(mocap=True).add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="bowl")
    body = spec.worldbody.add_body(pos=[0, 0, -0.05])  # 15 cm from the shell
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.02, 0.01])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.ncon > 0


def test_the_depth_render_draws_the_mesh(ball_mm):
    env = gym.make("InspectSurface-v1", part=str(ball_mm), part_units="mm", noise="ideal")
    obs, info = env.reset(seed=1)
    depth = env.unwrapped.sensor.render_depth(env.unwrapped.data)
    h, w = depth.shape
    centre = float(np.median(depth[h // 2 - 2 : h // 2 + 3, w // 2 - 2 : w // 2 + 3]))
    assert centre == pytest.approx(info["standoff_m"], abs=3e-3)
    env.close()


def _first_hits(o, d, tri_v):
    """Moller-Trumbore against every triangle: (distance, triangle, barycentric) of the first."""
    a, b, c = tri_v[:, 0], tri_v[:, 1], tri_v[:, 2]
    e1, e2 = b - a, c - a
    pv = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tv = o - a
        u = np.einsum("ij,ij->i", tv, pv) * inv
        qv = np.cross(tv, e1)
        v = (qv @ d) * inv
        t = np.einsum("ij,ij->i", e2, qv) * inv
    ok = (np.abs(det) > 1e-18) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    if not ok.any():
        return math.inf, -1, None
    k = int(np.nonzero(ok)[0][np.argmin(t[ok])])
    return float(t[k]), k, np.array([1 - u[k] - v[k], u[k], v[k]])


def test_error_recomputed_from_mesh_and_recorded_pose_matches_results(ball_mm, tmp_path):
    from inspect_env.evaluation import harness

    out = tmp_path / "run"
    argv = ["--scenario", "part", "--part", str(ball_mm), "--part-units", "mm"]
    argv += ["--episodes", "1", "--duration", "1.5", "--workers", "1", "--no-plots"]
    argv += ["--out", str(out)]
    assert harness.main(argv) == 0
    results = json.loads((out / "part" / "results.json").read_text())
    (ep,) = results["episodes"]
    rec = ep["part"]
    part = load_part(rec["path"], rec["units"], rec["scale"], rec["normals"])
    assert part.sha256 == rec["sha256"]
    R_wp = quat_to_matrix(ep["T_world_part"]["q_wxyz"])
    p_wp = np.asarray(ep["T_world_part"]["p_m"])
    tri_v = part.vertices[part.faces]
    with (out / "part" / "episodes" / f"{ep['seed']}.csv").open() as f:
        rows = list(csv.DictReader(f))
    errors = []
    for row in rows:
        p = np.array([float(row[f"p_world_cam_{c}"]) for c in "xyz"])
        q = [float(row[f"q_world_cam_{c}"]) for c in "wxyz"]
        z = quat_to_matrix(q)[:, 2]
        t, k, bary = _first_hits((p - p_wp) @ R_wp, z @ R_wp, tri_v)
        n = R_wp @ (bary @ part.corner_normals[k])
        n /= np.linalg.norm(n)
        n = -n if n @ z > 0 else n
        errors.append(math.degrees(math.acos(np.clip(-z @ n, -1, 1))))
        assert errors[-1] == pytest.approx(float(row["error_deg"]), abs=0.2)
    assert np.mean(errors[-10:]) == pytest.approx(ep["final_error_deg"], abs=0.2)


def test_part_flags_reach_every_command(ball_mm, tmp_path, capsys):
    from inspect_env.evaluation import harness, sweep
    from inspect_env.training.train import build_parser, env_kwargs

    bad = ["--scenario", "part", "--part", str(ball_mm), "--out", str(tmp_path / "y")]
    assert harness.main(bad) == 2  # 240 m across in metres
    assert "--part-units mm" in capsys.readouterr().err
    flags = ["--part", str(ball_mm), "--part-units", "mm", "--part-scale", "0.5"]
    kw = env_kwargs(build_parser().parse_args(flags), training=True)
    assert kw["part"] == (str(ball_mm),) and kw["part_units"] == "mm" and kw["part_scale"] == 0.5
    args = sweep.build_parser().parse_args(["--param", "theta_max_deg=20,40", "--scenario",
                                            "part", *flags])  # fmt: skip
    env = dict(sweep.job_of(sweep._spec(args), {}).env)
    assert env == {"part": (str(ball_mm),), "part_units": "mm", "part_scale": 0.5}
    # no --part: the part scenarios run on the shipped parts, the others on their own surfaces
    from inspect_env.scene.part_cli import shipped_parts, with_parts
    from inspect_env.scene.scenarios import get_scenario

    args = harness.build_parser().parse_args([])
    part, randomised = with_parts([get_scenario("part"), get_scenario("randomised")], args)
    assert part.env_options["part"] == shipped_parts() and len(shipped_parts()) == 4
    assert "part" not in randomised.env_options


def test_part_scan_records_coverage_and_draws_its_map(ball_mm, tmp_path):
    from inspect_env.evaluation import harness

    out = tmp_path / "scan"
    argv = ["--scenario", "part-scan", "--part", str(ball_mm), "--part-units", "mm"]
    argv += ["--episodes", "1", "--duration", "2", "--workers", "1", "--out", str(out)]
    assert harness.main(argv) == 0
    (ep,) = json.loads((out / "part-scan" / "results.json").read_text())["episodes"]
    assert 0.0 < ep["coverage_in_spec"] <= ep["coverage_seen"] <= 1.0
    assert ep["coverage_per_min"] == pytest.approx(ep["coverage_in_spec"] * 60 / 2.0, rel=0.05)
    assert ep["coverage_incidence_limit_deg"] == 30.0
    assert (out / "part-scan" / "coverage.png").read_bytes()[:4] == b"\x89PNG"
    assert "coverage in spec" in (out / "report.md").read_text()


def test_start_sampler_refuses_features_sharper_than_the_estimator_follows(ball_mm):
    env = gym.make("InspectSurfaceLite-v1", part=str(ball_mm), part_units="mm").unwrapped
    sampler = env._part_sampler
    n0 = np.array([0.0, 0.0, 1.0])

    def turned(deg):
        a = math.radians(deg)
        return np.array([[math.sin(a), 0.0, math.cos(a)]])

    hit = np.array([[0.01, 0.0, 0.0]])  # 1 cm from the anchor: a 4 cm sphere turns 14.5 deg
    assert sampler._sharp(turned(45.0), hit, np.zeros(3), n0)  # a weld toe
    assert not sampler._sharp(turned(12.0), hit, np.zeros(3), n0)  # a mild character line
    assert not sampler._sharp(turned(25.0), 2 * hit, np.zeros(3), n0)  # a 5 cm radius
    env.close()


def test_the_twin_rehearses_on_the_same_part(ball_mm):
    from inspect_env.cli.real import _twin_parser, _twin_scene
    from inspect_env.twin.mujoco_backend import MujocoTwinBackend, TwinSceneConfig, twin_serial

    args = _twin_parser().parse_args(["--scenario", "part", "--part", str(ball_mm),
                                      "--part-units", "mm"])  # fmt: skip
    scene = _twin_scene(args)
    assert scene.part == (str(ball_mm),) and scene.part_units == "mm"
    assert twin_serial(scene) != twin_serial(TwinSceneConfig("part", 0))  # the part is in it
    assert twin_serial(TwinSceneConfig("human-30", 0)) == twin_serial(TwinSceneConfig())
    backend = MujocoTwinBackend(scene)
    assert backend.env.episode.surface.kind.startswith("part:ball@")
    assert not backend._touches_surface()
    mocap = backend.env.scene.mocap_id
    cam = backend.env.sim.idx.site_camera
    backend.sim.data.mocap_pos[mocap] = backend.sim.data.site_xpos[cam] - [0, 0, 0.1]
    mujoco.mj_forward(backend.env.model, backend.sim.data)  # the ball through the camera
    assert backend._touches_surface()


def test_the_batched_env_takes_a_part(ball_mm):
    mode = "vector_entry_point"
    envs = gym.make_vec("InspectSurfaceLite-v1", num_envs=2, vectorization_mode=mode,
                        part=str(ball_mm), part_units="mm")  # fmt: skip
    _, info = envs.reset(seed=0)
    assert all(k.startswith("part:ball@") for k in info["surface_kind"])
    _, _, terminated, _, info = envs.step(np.zeros((2, 6)))
    assert not terminated.any() and np.isfinite(info["error_deg"]).all()
    envs.close()


def test_aligned_pose_puts_the_axis_on_the_normal_by_the_smallest_turn():
    """Where the law takes a start (scene.part_start.aligned_pose): axis on -n, at the standoff
    along n from the anchor, turned by exactly the start's tilt (its roll kept)."""
    from inspect_env.core.frames import matrix_to_rotvec
    from inspect_env.scene.episode import camera_start
    from inspect_env.scene.part_start import aligned_pose

    rng = np.random.default_rng(7)
    for _ in range(25):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        anchor, tilt = rng.normal(size=3) * 0.2, math.radians(rng.uniform(1.0, 45.0))
        R, _ = camera_start(n, anchor, tilt, rng.uniform(0, 2 * math.pi),
                            rng.uniform(-1.0, 1.0), 0.3)  # fmt: skip
        R_al, p_al = aligned_pose(R, n, anchor, 0.3)
        np.testing.assert_allclose(R_al.T @ R_al, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R_al[:, 2], -n, atol=1e-12)
        np.testing.assert_allclose(p_al, anchor + 0.3 * n, atol=1e-12)
        turn = matrix_to_rotvec(R_al @ R.T)
        assert np.linalg.norm(turn) == pytest.approx(tilt, abs=1e-9)
        assert abs(turn @ R[:, 2]) < 1e-9  # about an axis across the optical axis: no roll


def test_start_sampler_refuses_a_start_the_noise_leaves_unmeasurable(ball_mm):
    """The ``unmeasurable`` rule with the episode's depth noise: a start on the 240 mm ball
    that the estimator measures through the D405's noise is kept; the same start through
    60x the axial noise (about 6 mm at 0.3 m) is refused."""
    import dataclasses
    from collections import Counter

    from inspect_env.scene.part_start import aligned_pose

    env = gym.make("InspectSurfaceLite-v1", part=str(ball_mm), part_units="mm").unwrapped
    sampler, rng, refused = env._part_sampler, np.random.default_rng(0), Counter()
    ep = next(e for e in (sampler.draw(rng, 0, refused) for _ in range(200)) if e is not None)
    kind = sampler.kinds[0]
    aligned = aligned_pose(ep.R_world_cam, ep.normal_world, ep.anchor_world, env.cfg.standoff_m)
    args = (kind, ep.R_world_surface, ep.p_world_surface, (ep.R_world_cam, ep.p_world_cam),
            aligned, ep.normal_world)  # fmt: skip
    assert not sampler._unmeasurable(*args, ep.noise)
    loud = dataclasses.replace(ep.noise, axial_scale=60.0)
    assert sampler._unmeasurable(*args, loud)
    env.close()


def test_part_scan_operator_slows_where_the_normal_turns_fast(ball_mm):
    """turn_rate_along on the 240 mm ball is its curvature, 1 / 0.12 m; with
    part_scan_turn_frac the operator's speed is that fraction of v_max / standoff over it (or
    the set speed, if lower), at the start and at every step."""
    from inspect_env.robot.model import site_T_world

    kw = dict(part=str(ball_mm), part_units="mm", operator={"kind": "scan", "speed_mps": 0.05})
    env = gym.make("InspectSurfaceLite-v1", part_scan_turn_frac=0.8, **kw).unwrapped
    _, info = env.reset(seed=1)
    omega = env.cfg.v_max_mps / env.cfg.standoff_m
    for step in range(3):
        ep, T = env.episode, site_T_world(env.data, env.sim.idx.site_camera)
        rate = env._part_sampler.turn_rate_along(
            env._active_part, ep.R_world_surface, ep.p_world_surface, T[:3, 3], T[:3, 2],
            T[:3, :2] @ env.operator.direction_cam,
        )  # fmt: skip
        assert rate == pytest.approx(1 / 0.12, rel=0.03)
        if step == 0:
            assert info["operator_speed_mps"] == pytest.approx(0.8 * omega / rate, rel=1e-9)
        env.step(np.zeros(6))
        assert env.operator.speed_mps == pytest.approx(0.8 * omega / rate, rel=0.02)  # 0.032
    env.close()
    env = gym.make("InspectSurfaceLite-v1", **kw).unwrapped  # no cap: the set speed
    assert env.reset(seed=1)[1]["operator_speed_mps"] == 0.05
    env.close()


def _scan_plate(plate, lookahead_m: float, steps: int):
    """The paper's law under a fast scanning operator (5 cm/s, 10 s legs) over a 20 cm plate;
    per step: the operator's heading in the world, whether the true axis meets the part."""
    from inspect_env.controllers.policy import AdmittancePolicy
    from inspect_env.robot.model import site_T_world

    env = gym.make(
        "InspectSurfaceLite-v1",
        part=str(plate),
        part_tilt_deg=(0.0, 0.0),
        initial_error_deg=(5.0, 5.0),
        part_scan_lookahead_m=lookahead_m,
        operator={"kind": "scan", "speed_mps": 0.05, "leg_s": 10.0},
    ).unwrapped
    obs, _ = env.reset(seed=2)
    policy = AdmittancePolicy.for_env(env)
    headings, on_part = [], []
    for _ in range(steps):
        obs, _, terminated, _, info = env.step(policy.act(obs))
        T = site_T_world(env.data, env.sim.idx.site_camera)
        headings.append(T[:3, :2] @ env.operator.heading_cam(env.cfg.ctrl_dt_s))
        on_part.append(bool(np.isfinite(env._part_hits(env.data, T[:3, 3], T[:3, 2][None]))[0]))
        if terminated:
            break
    env.close()
    return np.array(headings), np.array(on_part), info


def test_part_scan_operator_turns_around_before_the_axis_leaves_the_part(tmp_path):
    """Without part_scan_lookahead_m a 5 cm/s leg of 10 s runs the optical axis off a 20 cm
    plate; with it (1 cm) the operator turns where the surface 1 cm ahead stops being
    inspectable (the aligned ROI off the plate), so the axis stays on the plate."""
    plate = write_mesh(tmp_path / "plate.stl", *box((0.1, 0.1, 0.005)))
    _, on_part, info = _scan_plate(plate, 0.0, 150)
    assert not on_part.all()  # the control: the raster runs off the plate
    headings, on_part, info = _scan_plate(plate, 0.01, 150)
    assert on_part.all() and not info["collision"]
    turns = np.flatnonzero(np.einsum("ij,ij->i", headings[1:], headings[:-1]) < 0)
    assert len(turns) >= 1  # 5 s at 5 cm/s on a plate whose ROI-safe middle is ~15 cm


def test_operator_turn_around_reverses_the_heading_and_restarts_the_leg():
    from inspect_env.scene.operators import Operator, OperatorConfig

    op = Operator(OperatorConfig(kind="scan", speed_mps=0.02, leg_s=1.0, roll_rate_hz=0.0))
    op.reset(np.random.default_rng(0))
    dt = 0.1
    for _ in range(7):
        op.command(dt)
    before = op.heading_cam(dt)
    op.turn_around(dt)
    assert np.allclose(op.heading_cam(dt), -before)
    cmds = [op.command(dt)[:2] for _ in range(9)]  # a full leg (1 s) the new way
    assert all(np.allclose(c, -0.02 * before) for c in cmds)
    op.command(dt)
    assert np.allclose(op.command(dt)[:2], 0.02 * before)  # the next leg: back again
