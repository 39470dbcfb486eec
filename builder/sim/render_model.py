"""A render-only copy of a task's joint scene whose meshes have fewer triangles.

In Mesa's software rasterizer (llvmpipe) most of a top-camera frame's cost is the ViperX meshes'
triangles: 60.6k are drawn per frame, two thirds of them in the grippers' parts, whose threaded bolts
and fillets are a few pixels across in the top view. :func:`load_render_model` compiles the task's
joint scene from gym-aloha's XML with every mesh replaced by a copy simplified by quadric edge
collapse (``fast-simplification``, a wrapper of Fast-Quadric-Mesh-Simplification). At the defaults a
frame draws 28.7k mesh triangles, for about 0.6 of the full meshes' draw CPU at 480x640, and keeps an
SSIM of 0.996 or more against the full meshes' frame, with the red object's centroid and area (the
vision detectors' features) unchanged (see the constants below and
``tests/benchmarks/bench_render.py``). Small parts, such as the grippers' threaded bolts that the collapse
cannot take down, can be drawn as convex hulls instead (:func:`hull_small_parts`, ``HULL_BELOW_MM``;
the ``"hulls"`` meshes, not the default).

The render model has the joint scene's kinematic tree, bodies, joints, geoms and ``qpos`` layout,
so a recorded ``qpos`` row draws unchanged (see :func:`silentfail.builder.sim.render.top_camera`).
Only the meshes' vertices and faces differ (and with them the inertias MuJoCo derives from mesh
geoms): physics never uses this model.

The simplified meshes are computed once per machine (about a second per task) and cached under
``$SILENTFAIL_CACHE/render_meshes`` (default ``~/.cache/silentfail/render_meshes``), keyed by a hash of
gym-aloha's XML and mesh files, the simplification settings, and the versions of
``fast-simplification`` and MuJoCo; a changed asset or version gives a new key, and the meshes are
simplified again. The cache file is written under a temporary name and renamed into place, so
concurrent workers never read a half-written file.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .render import set_fast_quality
from .scenes import apply_fixes, assets_dir, load_scene
from .tasks import get_task

# Fraction of each mesh's triangles the render model aims for. Measured over 50 recorded frames of both
# tasks at 480x640 (tests/benchmarks/bench_render.py, llvmpipe on the shared 2-core machine, two runs,
# draw CPU against the full meshes' in the same run), with SIMPLIFY_AGG: 0.5 draws 33.0k mesh
# triangles per frame instead of 60.6k (0.64 and 0.69 of the CPU), 0.25 draws 28.7k (0.57 and 0.62,
# SSIM >= 0.9966, the vision features unchanged), 0.1 and 0.05 draw 27.9k for no further gain (0.62
# to 0.65) while the red object's centroid starts to move (0.05 px). Below 0.25 the collapse stops at
# SIMPLIFY_AGG's error cap rather than at the ratio, so 0.25 is the knee of the curve.
SIMPLIFY_RATIO = 0.25
# fast-simplification's aggressiveness: its collapse threshold rises as 1e-9 * (k + 3) ** agg over at
# most 100 passes k, in the squared units of the vertices (millimetres here, see simplify_mesh), so it
# also caps the error of the last collapses. 4.5 ends near 1.1 mm^2, about a millimetre: under a
# pixel, which spans 2 to 2.7 mm of the arms and table at 480x640. Meshes that cannot reach the target
# stop there (the gripper's threaded bolts keep two thirds of their faces even at agg 7), where the
# library's default 7, ending near 1e5 mm^2, goes on collapsing until parts fold over. Measured at
# ratio 0.25 as above (4.5 and 7 in one run, the others in another): agg 4 draws 34.3k triangles
# (0.69 of the CPU, SSIM >= 0.998), 4.5 28.7k (0.62, >= 0.9966), 5 25.7k (0.60, >= 0.985), 5.5 24.3k
# (0.57, >= 0.982, the red centroid moves 1.3 px and its area 45 px), 7 23.3k (0.57, >= 0.975, 2 px
# and 70 px).
SIMPLIFY_AGG = 4.5
# No mesh is simplified below this many triangles, and smaller ones are kept whole (the tabletop has
# 12): they cost next to nothing to draw, and a few collapses already change their shape.
MIN_MESH_FACES = 200
# Small parts: a mesh's connected components whose largest extent is under HULL_BELOW_MM (mm) can be
# drawn as the convex hull of their vertices snapped to a HULL_GRID_MM grid. The gripper's eight bolts
# (4.8 mm across, 15 mm long, a pixel or two in the top view) are 800 to 990 threaded faces each, and the
# quadric collapse cannot take their threads down (it stops at two thirds of the gripper's faces, see
# SIMPLIFY_AGG); their hull on a 0.5 mm grid is about 60 faces, and every vertex of the part lies within
# 0.1 mm of it. A build draws them so only when asked (meshes "hulls", `silentfail build
# --small-part-hulls`): the published datasets were drawn without. Measured with
# tests/benchmarks/bench_render.py --hulls 0,10,20,30 (50 frames of both tasks, 480x640): 10 mm catches no
# bolt, 20 mm all of them (19.2k triangles a frame, 0.59 of the full meshes' draw CPU against the render
# model's 0.68, SSIM and the red object's features as the render model's), 30 mm adds nothing more.
HULL_BELOW_MM = 20.0
HULL_GRID_MM = 0.5
# The structural similarity (:func:`ssim`) every frame of the render model keeps against the full
# meshes' frame of the same qpos; tests/builder/test_render_model.py checks it. The measured worst
# frame at the defaults is 0.9966, and the next step of simplification (agg 5) falls to 0.985.
MIN_SSIM = 0.99

# Version of what a cache file holds and how it is derived; bump it when that changes.
_CACHE_FORMAT = 1


def cache_dir() -> Path:
    """Return the directory of the simplified-mesh cache (``$SILENTFAIL_CACHE/render_meshes``).

    ``SILENTFAIL_CACHE`` defaults to ``~/.cache/silentfail``, the cache root ``.ci/setup`` uses.
    """
    root = os.environ.get("SILENTFAIL_CACHE") or Path.home() / ".cache" / "silentfail"
    return Path(root) / "render_meshes"


def _scene_path(task: str, assets: Path) -> Path:
    return assets / get_task(task).scene_files["joint"]


def asset_digest(task: str, assets: Path | None = None) -> str:
    """Hash the files a task's joint scene is compiled from: every XML file and every mesh it uses.

    Every XML file of the assets folder is hashed, since the scene includes others and any of them
    may set a mesh's scale; the mesh files are those the scene names.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        assets: gym-aloha's assets folder (default: the installed one, :func:`assets_dir`).

    Returns:
        A hex SHA-256 digest.

    Raises:
        FileNotFoundError: If the scene or one of its mesh files is missing.
    """
    assets = Path(assets or assets_dir())
    scene = _scene_path(task, assets)
    if not scene.is_file():
        raise FileNotFoundError(f"no joint scene for task {task!r} at {scene}")
    spec = mujoco.MjSpec.from_file(str(scene))
    mesh_dir = Path(spec.modelfiledir) / spec.meshdir
    files = sorted(set(assets.glob("*.xml")) | {mesh_dir / mesh.file for mesh in spec.meshes if mesh.file})
    digest = hashlib.sha256()
    for path in files:
        if not path.is_file():
            raise FileNotFoundError(f"mesh file {path} of the {task!r} scene is missing")
        digest.update(os.path.relpath(path, assets).encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def cache_key(
    task: str,
    ratio: float,
    agg: float = SIMPLIFY_AGG,
    assets: Path | None = None,
    hull_below_mm: float = 0.0,
) -> str:
    """The cache key of a task's simplified meshes: assets, simplification settings, library versions.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        ratio: Fraction of each mesh's triangles kept.
        agg: fast-simplification's aggressiveness (see ``SIMPLIFY_AGG``).
        assets: gym-aloha's assets folder (default: the installed one).
        hull_below_mm: Parts under this extent are drawn as hulls (see ``HULL_BELOW_MM``).

    Returns:
        A 24-character hex key.
    """
    parts = {
        "format": _CACHE_FORMAT,
        "task": task,
        "assets": asset_digest(task, assets),
        "ratio": float(ratio),
        "agg": float(agg),
        "min_mesh_faces": MIN_MESH_FACES,
        "fast_simplification": importlib.metadata.version("fast-simplification"),
        # MuJoCo compiles the meshes that are simplified (it merges repeated STL vertices).
        "mujoco": mujoco.__version__,
    }
    if hull_below_mm > 0:  # only then: the keys of meshes made without hulls stay what they were
        parts["hull"] = {"below_mm": float(hull_below_mm), "grid_mm": HULL_GRID_MM}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:24]


def _geom_frame_vertices(model: mujoco.MjModel, mesh: int) -> np.ndarray:
    """(V, 3) vertices of a compiled mesh in the frame its geoms' ``pos``/``quat`` refer to (m).

    The compiler scales a mesh file's vertices and then moves them to the mesh's own inertial frame
    (``mesh_pos``, ``mesh_quat``), moving its geoms by the inverse; undoing that move gives vertices
    that, with scale 1, compile back to the same geometry under the XML's unchanged geom poses.
    """
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    vertices = model.mesh_vert[start : start + count].astype(np.float64)
    rotation = np.empty(9)
    mujoco.mju_quat2Mat(rotation, model.mesh_quat[mesh])
    return vertices @ rotation.reshape(3, 3).T + model.mesh_pos[mesh]


def hull_small_parts(
    vertices: np.ndarray, faces: np.ndarray, below_mm: float, grid_mm: float = HULL_GRID_MM
) -> tuple[np.ndarray, np.ndarray]:
    """Replace each small part of a mesh by the convex hull of its vertices snapped to a grid.

    A part is a connected component of the faces' vertex graph. Those whose largest extent is under
    ``below_mm`` become the outward-facing triangles of the convex hull of their vertices rounded to
    ``grid_mm``; a part too flat to have a hull at that grid keeps its faces, as do the larger ones.

    Args:
        vertices: (V, 3) vertex positions (m).
        faces: (F, 3) vertex indices of each triangle.
        below_mm: The extent (mm) under which a part is replaced; 0 replaces none.
        grid_mm: The grid the vertices are snapped to (mm); it bounds how far a hull vertex moves.

    Returns:
        ``(vertices, faces)``: (V', 3) float64 and (F', 3) int32 arrays, without unused vertices.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import ConvexHull, QhullError

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if below_mm <= 0 or len(faces) == 0:
        return vertices, faces.astype(np.int32)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(vertices),) * 2)
    part = connected_components(graph, directed=False)[1][faces[:, 0]]
    keep = np.ones(len(faces), bool)
    points, triangles, offset = [vertices], [], len(vertices)
    for k in np.unique(part):
        used = np.unique(faces[part == k])
        if np.ptp(vertices[used], axis=0).max() * 1e3 >= below_mm:
            continue
        snapped = np.unique(np.round(vertices[used] * 1e3 / grid_mm), axis=0) * (grid_mm * 1e-3)
        try:
            hull = ConvexHull(snapped)
        except QhullError:  # flat or too small at this grid: keep its own faces
            continue
        tri = hull.simplices.copy()
        corner = snapped[tri]
        normal = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])
        inward = np.einsum("ij,ij->i", normal, hull.equations[:, :3]) < 0
        tri[inward] = tri[inward][:, ::-1]  # qhull does not orient its facets; MuJoCo culls by winding
        keep[part == k] = False
        points.append(snapped)
        triangles.append(tri + offset)
        offset += len(snapped)
    all_points = np.concatenate(points)
    all_faces = np.concatenate([faces[keep], *triangles])
    used = np.unique(all_faces)
    index = np.full(len(all_points), -1, np.int64)
    index[used] = np.arange(len(used))
    return all_points[used], index[all_faces].astype(np.int32)


def simplify_mesh(
    vertices: np.ndarray, faces: np.ndarray, ratio: float, agg: float = SIMPLIFY_AGG
) -> tuple[np.ndarray, np.ndarray]:
    """Simplify one triangle mesh towards ``ratio`` of its faces by quadric edge collapse.

    Args:
        vertices: (V, 3) vertex positions (m).
        faces: (F, 3) vertex indices of each triangle.
        ratio: Fraction of the faces to aim for, in (0, 1]; no mesh goes below ``MIN_MESH_FACES``
            faces, so smaller ones, and any mesh at ratio 1, are returned unchanged.
        agg: fast-simplification's aggressiveness (see ``SIMPLIFY_AGG``).

    Returns:
        ``(vertices, faces)``: (V', 3) float64 and (F', 3) int32 arrays. F' is ``ratio * F`` where
        the mesh allows it; the collapse stops earlier where every remaining collapse would fold a
        triangle over or cost more than ``agg`` allows.
    """
    import fast_simplification

    faces = np.asarray(faces, dtype=np.int32)
    vertices = np.asarray(vertices, dtype=np.float64)
    target = max(int(round(ratio * len(faces))), MIN_MESH_FACES)
    if target >= len(faces):
        return vertices, faces
    # The collapse thresholds follow a fixed schedule in squared distance units (see SIMPLIFY_AGG), so
    # the mesh is simplified in millimetres, the ViperX assets' own unit, where the schedule starts
    # near (0.0004 mm)^2 and passes the details' errors in order; in metres its first threshold would
    # already be (0.4 mm)^2, and most collapses would pass at once, in no order of error.
    points, simplified = fast_simplification.simplify(vertices * 1e3, faces, target_count=target, agg=agg)
    return points * 1e-3, simplified.astype(np.int32)


@dataclass(frozen=True)
class RenderMeshes:
    """A task's simplified meshes, as cached.

    Attributes:
        path: The cache file they were read from or written to.
        meshes: Mesh name -> ``(vertices, faces)``: (V, 3) float64 positions in the geoms' frame (m)
            and (F, 3) int32 triangles.
        from_cache: Whether they were read from an existing cache file (False: simplified now).
    """

    path: Path
    meshes: dict[str, tuple[np.ndarray, np.ndarray]]
    from_cache: bool


def _read_cache(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    try:
        with np.load(path, allow_pickle=False) as stored:
            names = [str(name) for name in stored["names"]]
            return {name: (stored[f"vert_{i}"], stored[f"face_{i}"]) for i, name in enumerate(names)}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None  # missing, or unreadable (truncated by a full disk, say): simplify again, replace it


def _write_cache(path: Path, meshes: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """Write ``meshes`` to ``path`` atomically: a temporary file in the same folder, then a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"names": np.array(list(meshes))}
    for i, (vertices, faces) in enumerate(meshes.values()):
        arrays[f"vert_{i}"], arrays[f"face_{i}"] = vertices, faces
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as file:
            np.savez(file, **arrays)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)  # another worker may have written the same file: either copy is whole
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def render_meshes(
    task: str,
    ratio: float = SIMPLIFY_RATIO,
    agg: float = SIMPLIFY_AGG,
    assets: Path | None = None,
    cache: Path | None = None,
    hull_below_mm: float = 0.0,
) -> RenderMeshes:
    """A task's simplified meshes, from the cache or simplified now and cached.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        ratio: Fraction of each mesh's triangles aimed for, in (0, 1].
        agg: fast-simplification's aggressiveness (see ``SIMPLIFY_AGG``).
        assets: gym-aloha's assets folder (default: the installed one).
        cache: The cache folder (default: :func:`cache_dir`).
        hull_below_mm: Parts under this extent (mm) are drawn as hulls (:func:`hull_small_parts`)
            before the collapse; 0 keeps them.

    Returns:
        The meshes and where they came from.

    Raises:
        ValueError: If ``ratio`` is not in (0, 1], ``agg`` is not positive or ``hull_below_mm`` negative.
    """
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"ratio must be in (0, 1], got {ratio!r}")
    if not agg > 0.0:
        raise ValueError(f"agg must be > 0, got {agg!r}")
    if not hull_below_mm >= 0.0:
        raise ValueError(f"hull_below_mm must be >= 0, got {hull_below_mm!r}")
    assets = Path(assets or assets_dir())
    key = cache_key(task, ratio, agg, assets, hull_below_mm)
    path = Path(cache or cache_dir()) / f"{task}-{key}.npz"
    meshes = _read_cache(path)
    if meshes is not None:
        return RenderMeshes(path, meshes, from_cache=True)
    full = mujoco.MjModel.from_xml_path(str(_scene_path(task, assets)))
    meshes = {}
    for mesh in range(full.nmesh):
        start, count = full.mesh_faceadr[mesh], full.mesh_facenum[mesh]
        faces = full.mesh_face[start : start + count]
        vertices, faces = hull_small_parts(_geom_frame_vertices(full, mesh), faces, hull_below_mm)
        meshes[full.mesh(mesh).name] = simplify_mesh(vertices, faces, ratio, agg)
    _write_cache(path, meshes)
    return RenderMeshes(path, meshes, from_cache=False)


def load_render_model(
    task: str,
    ratio: float = SIMPLIFY_RATIO,
    agg: float = SIMPLIFY_AGG,
    assets: Path | None = None,
    cache: Path | None = None,
    hull_below_mm: float = 0.0,
) -> mujoco.MjModel:
    """Compile the render-only joint scene of ``task`` with simplified meshes.

    The task's physics fixes are applied as :func:`silentfail.builder.sim.scenes.load_scene` applies
    them (so the model's options match the joint scene's), and shadows and multisampling are off as
    :func:`silentfail.builder.sim.render.top_camera` sets them.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        ratio: Fraction of each mesh's triangles aimed for, in (0, 1] (1 compiles the full meshes
            through the same path).
        agg: fast-simplification's aggressiveness (see ``SIMPLIFY_AGG``).
        assets: gym-aloha's assets folder (default: the installed one).
        cache: The cache folder (default: :func:`cache_dir`).
        hull_below_mm: Parts under this extent (mm) are drawn as hulls (see ``HULL_BELOW_MM``).

    Returns:
        The compiled render model; its ``nq`` and ``qpos`` layout are the joint scene's.

    Raises:
        ValueError: If a setting is out of range, or the cached meshes are not the scene's.
    """
    assets = Path(assets or assets_dir())
    meshes = render_meshes(task, ratio, agg, assets, cache, hull_below_mm).meshes
    spec = mujoco.MjSpec.from_file(str(_scene_path(task, assets)))
    if sorted(mesh.name for mesh in spec.meshes) != sorted(meshes):
        raise ValueError(f"the cached meshes {sorted(meshes)} are not the scene's meshes")
    for mesh in spec.meshes:
        vertices, faces = meshes[mesh.name]
        # The vertices are already scaled and in the geoms' frame (see _geom_frame_vertices).
        mesh.file = ""
        mesh.scale = [1.0, 1.0, 1.0]
        mesh.refpos, mesh.refquat = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
        mesh.uservert = vertices.ravel().tolist()
        mesh.userface = faces.ravel().tolist()
    model = spec.compile()
    apply_fixes(model, get_task(task).physics_fixes)
    set_fast_quality(model)
    return model


# What a build may draw its frames from: the render model, the render model with its small parts as
# hulls, or the joint scene's own full meshes.
MESHES = ("simplified", "full", "hulls")


def _check_meshes(meshes: str) -> None:
    if meshes not in MESHES:
        raise ValueError(f"meshes must be one of {', '.join(MESHES)}, got {meshes!r}")


def render_scene(task: str, meshes: str = "simplified") -> mujoco.MjModel:
    """The model to draw a task's recorded joint-scene ``qpos`` from, for ``top_camera``.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        meshes: ``"simplified"``: :func:`load_render_model` with this module's settings (its meshes
            simplified once per machine and cached); ``"hulls"``: the same with the parts under
            ``HULL_BELOW_MM`` drawn as hulls; ``"full"``: the joint scene itself
            (:func:`silentfail.builder.sim.scenes.load_scene`).

    Returns:
        A compiled model with the joint scene's ``qpos`` layout.

    Raises:
        ValueError: If ``meshes`` is not one of ``MESHES``.
    """
    _check_meshes(meshes)
    if meshes == "full":
        return load_scene(task, "joint")
    return load_render_model(task, hull_below_mm=_hull_bound(meshes))


def _hull_bound(meshes: str) -> float:
    return HULL_BELOW_MM if meshes == "hulls" else 0.0


def render_meshes_info(task: str, meshes: str = "simplified") -> dict:
    """What drew a dataset's frames, for its build record: JSON-ready, and equal for equal meshes.

    Args:
        task: ``"transfer"`` or ``"insertion"``.
        meshes: One of ``MESHES``.

    Returns:
        ``{"meshes": "full"}``, or for the others also the ``ratio``, the ``agg``, the
        ``fast_simplification`` version and the cache ``key`` (which hashes the assets too), and for
        ``"hulls"`` the ``hull_below_mm`` and ``hull_grid_mm``.

    Raises:
        ValueError: If ``meshes`` is not one of ``MESHES``.
    """
    _check_meshes(meshes)
    if meshes == "full":
        return {"meshes": "full"}
    hulls = {"hull_below_mm": HULL_BELOW_MM, "hull_grid_mm": HULL_GRID_MM} if meshes == "hulls" else {}
    return {
        "meshes": meshes,
        "ratio": SIMPLIFY_RATIO,
        "agg": SIMPLIFY_AGG,
        **hulls,
        "fast_simplification": importlib.metadata.version("fast-simplification"),
        "key": cache_key(task, SIMPLIFY_RATIO, SIMPLIFY_AGG, hull_below_mm=_hull_bound(meshes)),
    }


def ssim(a: np.ndarray, b: np.ndarray, sigma: float = 1.5) -> float:
    """Mean structural similarity of two images' luma (Wang et al. 2004, Gaussian window).

    Args:
        a: (H, W, 3) uint8 RGB image.
        b: (H, W, 3) uint8 RGB image of the same shape.
        sigma: Standard deviation of the Gaussian window in pixels (the paper's 1.5).

    Returns:
        The mean SSIM over the image, 1.0 for identical images.

    Raises:
        ValueError: If the shapes differ or are not (H, W, 3).
    """
    from scipy.ndimage import gaussian_filter

    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"images must both be (H, W, 3), got {a.shape} and {b.shape}")
    luma = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601, as most SSIM implementations use
    x, y = a.astype(np.float64) @ luma, b.astype(np.float64) @ luma
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2  # the paper's K1, K2 for 8-bit images

    def blur(image):
        # Truncated at 3.5 sigma: the paper's 11x11 window at sigma 1.5.
        return gaussian_filter(image, sigma, truncate=3.5)

    mu_x, mu_y = blur(x), blur(y)
    var_x = blur(x * x) - mu_x**2
    var_y = blur(y * y) - mu_y**2
    cov = blur(x * y) - mu_x * mu_y
    ssim_map = ((2 * mu_x * mu_y + c1) * (2 * cov + c2)) / ((mu_x**2 + mu_y**2 + c1) * (var_x + var_y + c2))
    return float(ssim_map.mean())
