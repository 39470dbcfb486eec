"""The render-only model: the joint scene's structure, simplified meshes, its frames, and its mesh cache."""

import shutil

import mujoco
import numpy as np
import pytest

from silentfail.builder.sim import render_model
from silentfail.builder.sim.render import top_camera
from silentfail.builder.sim.render_model import (
    HULL_GRID_MM,
    MIN_SSIM,
    SIMPLIFY_AGG,
    SIMPLIFY_RATIO,
    asset_digest,
    cache_key,
    hull_small_parts,
    load_render_model,
    render_meshes,
    render_meshes_info,
    render_scene,
    ssim,
)
from silentfail.builder.sim.scenes import assets_dir, load_scene
from silentfail.builder.sim.tasks import TASKS

SIZE = (96, 128)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One mesh cache for this module, so each task is simplified once and ~/.cache is left alone."""
    return tmp_path_factory.mktemp("render_meshes")


@pytest.fixture
def assets_copy(tmp_path):
    """A private copy of gym-aloha's assets folder, which a test may change."""
    return shutil.copytree(assets_dir(), tmp_path / "assets")


def _names(model, kind, count):
    return [mujoco.mj_id2name(model, kind, i) for i in range(count)]


def _poses(model):
    """Three joint-scene poses: the start pose, the left arm swung out, both arms reaching in."""
    start = model.qpos0.copy()
    swung, reaching = start.copy(), start.copy()
    swung[:3] += (0.8, -0.4, 0.3)
    reaching[[1, 2, 9, 10]] += (0.5, -0.5, 0.5, -0.5)
    return [start, swung, reaching]


@pytest.mark.parametrize("task", sorted(TASKS))
def test_render_model_has_the_joint_scenes_tree_and_qpos_layout(task, cache):
    """Same bodies, joints, geoms, nq and qpos layout as the joint scene; fewer mesh triangles."""
    full, render = load_scene(task, "joint"), load_render_model(task, cache=cache)
    assert render.nq == full.nq and render.nv == full.nv
    assert _names(render, mujoco.mjtObj.mjOBJ_BODY, render.nbody) == _names(
        full, mujoco.mjtObj.mjOBJ_BODY, full.nbody
    )
    assert _names(render, mujoco.mjtObj.mjOBJ_JOINT, render.njnt) == _names(
        full, mujoco.mjtObj.mjOBJ_JOINT, full.njnt
    )
    assert _names(render, mujoco.mjtObj.mjOBJ_GEOM, render.ngeom) == _names(
        full, mujoco.mjtObj.mjOBJ_GEOM, full.ngeom
    )
    np.testing.assert_array_equal(render.body_parentid, full.body_parentid)
    np.testing.assert_array_equal(render.jnt_qposadr, full.jnt_qposadr)
    np.testing.assert_array_equal(render.jnt_type, full.jnt_type)
    np.testing.assert_array_equal(render.qpos0, full.qpos0)
    assert render.nmesh == full.nmesh
    assert render.nmeshface < 0.6 * full.nmeshface
    # The physics fixes and the fast rendering settings, as load_scene and top_camera give them.
    assert render.opt.cone == full.opt.cone and render.opt.impratio == full.opt.impratio
    assert render.vis.quality.shadowsize == 0 and render.vis.quality.offsamples == 0


@pytest.mark.parametrize("task", sorted(TASKS))
def test_render_model_frames_differ_from_full_meshes_but_keep_the_ssim_bound(task, cache):
    """Drawn through top_camera, the render model's frames are not the full model's, and SSIM >= MIN_SSIM."""
    full, render = load_scene(task, "joint"), load_render_model(task, cache=cache)
    poses = _poses(full)
    with top_camera(full, *SIZE) as draw_full, top_camera(render, *SIZE) as draw_render:
        pairs = [(draw_full(q), draw_render(q)) for q in poses]
    # The object bodies sit at qpos0's positions, and the arms moved between the poses.
    assert not np.array_equal(pairs[0][0], pairs[1][0])
    for reference, frame in pairs:
        assert frame.shape == (*SIZE, 3) and frame.dtype == np.uint8
        assert not np.array_equal(reference, frame)
        assert ssim(reference, frame) >= MIN_SSIM


def _box(center, half):
    """A closed, outward-wound box: 8 vertices, 12 triangles (m)."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    faces = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1]]
    faces += [[2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return np.asarray(center) + corners * half, np.array(faces)


def _sphere(center, radius, n=20):
    """A closed UV sphere of 2 * n * (n - 1) outward-wound triangles (m)."""
    theta, phi = np.linspace(0, np.pi, n + 1)[1:-1], np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack(np.meshgrid(theta, phi, indexing="ij"), -1).reshape(-1, 2)
    points = np.c_[
        np.sin(ring[:, 0]) * np.cos(ring[:, 1]), np.sin(ring[:, 0]) * np.sin(ring[:, 1]), np.cos(ring[:, 0])
    ]
    points = np.vstack([[0, 0, 1], points, [0, 0, -1]]) * radius + center
    faces, last = [], len(points) - 1
    at = lambda i, j: 1 + i * n + j % n  # noqa: E731
    for j in range(n):
        faces += [[0, at(0, j), at(0, j + 1)], [last, at(n - 2, j + 1), at(n - 2, j)]]
        for i in range(n - 2):
            faces += [[at(i, j), at(i + 1, j), at(i + 1, j + 1)], [at(i, j), at(i + 1, j + 1), at(i, j + 1)]]
    return points, np.array(faces)


def _signed_volume(vertices, faces):
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6


def test_small_parts_become_outward_hulls_and_large_ones_are_kept():
    """A 4 mm sphere of 760 faces becomes its hull on the grid (fewer faces, outward, within the grid's
    reach of it); a 100 mm box and a flat 3 mm square are kept face for face."""
    box_v, box_f = _box([0.0, 0.0, 0.0], 0.05)
    ball_v, ball_f = _sphere(np.array([0.2, 0.0, 0.0]), 0.002)
    flat_v = np.array([[0.3, 0, 0], [0.303, 0, 0], [0.303, 0.003, 0], [0.3, 0.003, 0]])
    flat_f = np.array([[0, 1, 2], [0, 2, 3]])
    vertices = np.vstack([box_v, ball_v, flat_v])
    faces = np.vstack([box_f, ball_f + len(box_v), flat_f + len(box_v) + len(ball_v)])
    out_v, out_f = hull_small_parts(vertices, faces, below_mm=20)
    assert out_f.dtype == np.int32 and out_v.shape[1] == 3
    assert set(np.unique(out_f)) == set(range(len(out_v)))  # no unused vertex left
    faces_at = {tuple(np.round(out_v[f], 9).ravel()) for f in out_f}
    for part_v, part_f in ((box_v, box_f), (flat_v, flat_f)):
        assert all(tuple(np.round(part_v[f], 9).ravel()) in faces_at for f in part_f)
    hull_f = np.array([f for f in out_f if out_v[f][:, 0].min() > 0.15 and out_v[f][:, 0].max() < 0.25])
    assert 0 < len(hull_f) < len(ball_f) / 4
    # Outward: the hull encloses a positive volume near the sphere's (the grid moves points <= 0.43 mm).
    assert _signed_volume(ball_v, ball_f) > 0
    assert _signed_volume(out_v, hull_f) == pytest.approx(_signed_volume(ball_v, ball_f), rel=0.5)
    reach = HULL_GRID_MM * 1e-3 * np.sqrt(3) / 2
    ball_hull = out_v[np.unique(hull_f)]
    distance = np.linalg.norm(ball_hull[:, None] - ball_v[None], axis=-1).min(axis=1)
    assert distance.max() <= reach + 1e-12
    # Nothing is replaced at 0, or when every part is larger than the bound.
    for below in (0.0, 1.0):
        same_v, same_f = hull_small_parts(vertices, faces, below_mm=below)
        np.testing.assert_array_equal(same_f, faces)
        np.testing.assert_array_equal(same_v, vertices)


def test_hulled_render_model_keeps_the_layout_and_the_ssim_bound(cache):
    """With the gripper's bolts as hulls the model has the joint scene's qpos layout, fewer triangles
    than the default render model, its own cache key (the default's key is unchanged), and frames
    within MIN_SSIM of the full meshes'."""
    full = load_scene("transfer", "joint")
    default = load_render_model("transfer", cache=cache)
    hulled = load_render_model("transfer", cache=cache, hull_below_mm=20)
    assert hulled.nq == full.nq and hulled.nmesh == full.nmesh
    assert hulled.nmeshface < 0.75 * default.nmeshface
    assert cache_key("transfer", SIMPLIFY_RATIO, SIMPLIFY_AGG, hull_below_mm=0.0) == cache_key(
        "transfer", SIMPLIFY_RATIO, SIMPLIFY_AGG
    )
    assert cache_key("transfer", SIMPLIFY_RATIO, SIMPLIFY_AGG, hull_below_mm=20) != cache_key(
        "transfer", SIMPLIFY_RATIO, SIMPLIFY_AGG
    )
    with top_camera(full, *SIZE) as draw_full, top_camera(hulled, *SIZE) as draw_hulled:
        for q in _poses(full):
            assert ssim(draw_full(q), draw_hulled(q)) >= MIN_SSIM
    with pytest.raises(ValueError, match="hull_below_mm must be >= 0, got -1"):
        render_meshes("transfer", cache=cache, hull_below_mm=-1)


def test_a_qpos_of_another_layout_is_refused(cache):
    """Drawing a transfer qpos (nq 23) with the insertion render model (nq 30) is a ValueError."""
    transfer = load_scene("transfer", "joint")
    render = load_render_model("insertion", cache=cache)
    with top_camera(render, *SIZE) as draw, pytest.raises(ValueError, match="nq=30"):
        draw(transfer.qpos0)


def test_render_scene_picks_the_meshes_and_the_record_names_them(monkeypatch, cache):
    """render_scene draws from simplified or full meshes; the build record says which, with the cache key."""
    monkeypatch.setenv("SILENTFAIL_CACHE", str(cache.parent / "record_cache"))
    full = load_scene("transfer", "joint")
    assert render_scene("transfer", "full").nmeshface == full.nmeshface
    assert render_scene("transfer").nmeshface < full.nmeshface  # "simplified" is the default
    assert render_meshes_info("transfer", "full") == {"meshes": "full"}
    assert render_scene("transfer", "hulls").nmeshface < render_scene("transfer").nmeshface
    hulls = render_meshes_info("transfer", "hulls")
    assert hulls["meshes"] == "hulls" and hulls["hull_below_mm"] == render_model.HULL_BELOW_MM > 0
    assert hulls["key"] == cache_key(
        "transfer", SIMPLIFY_RATIO, SIMPLIFY_AGG, hull_below_mm=render_model.HULL_BELOW_MM
    )
    info = render_meshes_info("transfer")
    assert info["meshes"] == "simplified" and (info["ratio"], info["agg"]) == (SIMPLIFY_RATIO, SIMPLIFY_AGG)
    assert info["key"] == cache_key("transfer", SIMPLIFY_RATIO, SIMPLIFY_AGG)
    with pytest.raises(ValueError, match="meshes must be one of"):
        render_scene("transfer", "coarse")


def test_full_ratio_compiles_back_to_the_same_frames(cache):
    """At ratio 1 the meshes pass through the cache and MjSpec unchanged: the frames are identical."""
    full, same = load_scene("transfer", "joint"), load_render_model("transfer", ratio=1.0, cache=cache)
    assert same.nmeshface == full.nmeshface
    with top_camera(full, *SIZE) as draw_full, top_camera(same, *SIZE) as draw_same:
        for q in _poses(full):
            np.testing.assert_array_equal(draw_full(q), draw_same(q))


def test_cached_meshes_load_without_simplifying_again(tmp_path, monkeypatch):
    """The second load reads the cache file: nothing is simplified, and the model compiles from it."""
    first = render_meshes("transfer", cache=tmp_path)
    assert not first.from_cache and first.path.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == [first.path.name]  # no temporary file left

    def refuse(*args, **kwargs):
        raise AssertionError("simplified again although the cache holds these meshes")

    monkeypatch.setattr(render_model, "simplify_mesh", refuse)
    again = render_meshes("transfer", cache=tmp_path)
    assert again.from_cache and again.path == first.path
    for name, (vertices, faces) in first.meshes.items():
        np.testing.assert_array_equal(again.meshes[name][0], vertices)
        np.testing.assert_array_equal(again.meshes[name][1], faces)
    model = load_render_model("transfer", cache=tmp_path)
    assert model.nmeshface == sum(len(faces) for _, faces in first.meshes.values())


def test_changed_asset_gives_a_new_key_and_is_simplified_again(assets_copy, tmp_path):
    """Changing one mesh file changes the asset hash, so the meshes are simplified again under a new key."""
    cache = tmp_path / "cache"
    before = render_meshes("transfer", assets=assets_copy, cache=cache)
    assert render_meshes("transfer", assets=assets_copy, cache=cache).from_cache
    digest = asset_digest("transfer", assets_copy)
    assert digest == asset_digest("transfer")  # an unchanged copy hashes as the installed assets
    # A binary STL's first 80 bytes are a free-form header: the bytes change, the geometry does not.
    stl = assets_copy / "vx300s_7_gripper.stl"
    data = bytearray(stl.read_bytes())
    data[:16] = b"silentfail test "
    stl.write_bytes(bytes(data))
    assert asset_digest("transfer", assets_copy) != digest
    after = render_meshes("transfer", assets=assets_copy, cache=cache)
    assert not after.from_cache and after.path != before.path
    assert before.path.is_file()  # the old entry is left for whoever still uses those assets
    np.testing.assert_array_equal(after.meshes["vx300s_7_gripper"][1], before.meshes["vx300s_7_gripper"][1])


def test_unreadable_cache_file_is_replaced(tmp_path):
    """A cache file that does not load (say, truncated by a full disk) is simplified again and rewritten."""
    path = render_meshes("transfer", cache=tmp_path).path
    path.write_bytes(path.read_bytes()[:100])
    again = render_meshes("transfer", cache=tmp_path)
    assert not again.from_cache and again.path == path
    assert render_meshes("transfer", cache=tmp_path).from_cache


def test_missing_mesh_file_is_a_clear_error(assets_copy):
    """An assets folder without one of the scene's meshes is refused, naming the file."""
    (assets_copy / "vx300s_9_gripper_bar.stl").unlink()
    with pytest.raises(FileNotFoundError, match="vx300s_9_gripper_bar.stl"):
        asset_digest("transfer", assets_copy)


@pytest.mark.parametrize("ratio", [0.0, -0.5, 1.5])
def test_ratio_outside_zero_one_is_refused(ratio, tmp_path):
    """A ratio outside (0, 1] is a ValueError naming the value."""
    with pytest.raises(ValueError, match=rf"ratio must be in \(0, 1\], got {ratio}"):
        render_meshes("transfer", ratio=ratio, cache=tmp_path)


def test_non_positive_agg_is_refused(tmp_path):
    """fast-simplification's aggressiveness must be positive."""
    with pytest.raises(ValueError, match="agg must be > 0, got 0"):
        render_meshes("transfer", agg=0, cache=tmp_path)


def test_ssim_is_one_for_equal_images_and_falls_with_distortion():
    """SSIM: 1 for identical images, lower for noise, lower still for more noise, and shapes must match."""
    rng = np.random.default_rng(0)
    image = np.zeros((64, 80, 3), np.uint8)
    image[16:48, 20:60] = (200, 40, 40)
    image[:, :10] = 120
    noisy = np.clip(image + rng.normal(0, 10, image.shape), 0, 255).astype(np.uint8)
    noisier = np.clip(image + rng.normal(0, 40, image.shape), 0, 255).astype(np.uint8)
    assert ssim(image, image) == pytest.approx(1.0)
    assert 1.0 > ssim(image, noisy) > ssim(image, noisier) > 0.0
    assert ssim(image, noisy) == pytest.approx(ssim(noisy, image))
    with pytest.raises(ValueError, match="must both be"):
        ssim(image, image[:, :40])


def test_cache_lives_under_silentfail_cache(monkeypatch, tmp_path):
    """The cache folder is $SILENTFAIL_CACHE/render_meshes, ~/.cache/silentfail/render_meshes by default."""
    monkeypatch.setenv("SILENTFAIL_CACHE", str(tmp_path))
    assert render_model.cache_dir() == tmp_path / "render_meshes"
    monkeypatch.delenv("SILENTFAIL_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert render_model.cache_dir() == tmp_path / "home" / ".cache" / "silentfail" / "render_meshes"
