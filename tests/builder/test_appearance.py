"""Per-episode appearance (camera mount, lights, table): drawn per attempt, recorded, video only."""

import dataclasses
import json

import numpy as np
import pytest

from silentfail.builder.config import BuildConfig
from silentfail.builder.sim import appearance as app
from silentfail.builder.sim.render import top_camera
from silentfail.builder.sim.render_model import render_scene
from silentfail.eval.data.criteria import labels_from_criteria
from silentfail.eval.data.schema import read_parquet

TASK = "insertion_bump"
SEED = 42  # its first three attempts hold a true success and two bumped-out pegs


def _identity(n_lights: int) -> app.Appearance:
    zeros, ones = (0.0,) * n_lights, (1.0,) * n_lights
    return app.Appearance((0.0,) * 3, (0.0,) * 3, zeros, zeros, ones, 1.0, (0.2, 0.2, 0.2))


def test_draws_are_seeded_per_attempt_within_their_ranges():
    """The same (seed, attempt) draws the same appearance; others differ; every value is in its range."""
    draws = [app.draw_appearance(SEED, i, 3) for i in range(200)]
    assert draws[:5] == [app.draw_appearance(SEED, i, 3) for i in range(5)]
    assert draws[0] != app.draw_appearance(SEED + 1, 0, 3)
    assert len({d.table_rgb for d in draws}) == 200
    shifts, tilts = np.array([d.camera_shift_m for d in draws]), np.array([d.camera_tilt_deg for d in draws])
    assert np.abs(shifts).max() <= app.CAMERA_SHIFT_M and np.abs(shifts).max() > 0.8 * app.CAMERA_SHIFT_M
    assert np.abs(tilts).max() <= app.CAMERA_TILT_DEG
    scales = np.array([d.light_scale for d in draws])
    assert app.LIGHT_SCALE[0] <= scales.min() and scales.max() <= app.LIGHT_SCALE[1]
    row = draws[0].to_row()
    assert len(row) == 3 + 3 + 3 * 3 + 1 + 3 and all(k.startswith("appearance_") for k in row)
    assert row["appearance_table_rgb_g"] == draws[0].table_rgb[1]


def test_identity_appearance_draws_the_scenes_own_frame_and_a_draw_changes_it():
    """Remounting the camera at its own pose with the scene's lights and table draws the same pixels;
    a drawn appearance changes them; applying the identity again restores them exactly."""
    model = render_scene(TASK)
    n_lights = len(app.directional_lights(model))
    assert n_lights == 3
    qpos = model.qpos0.copy()
    with top_camera(model, 48, 64) as draw:
        scene = draw(qpos)
        set_appearance = app.appearance_setter(model)
        set_appearance(_identity(n_lights))
        np.testing.assert_array_equal(draw(qpos), scene)
        set_appearance(app.draw_appearance(SEED, 0, n_lights))
        varied = draw(qpos)
        assert np.abs(varied.astype(int) - scene).mean() > 1.0
        set_appearance(_identity(n_lights))
        np.testing.assert_array_equal(draw(qpos), scene)
    with pytest.raises(ValueError, match="appearance has 2 lights, the model 3"):
        set_appearance(dataclasses.replace(_identity(n_lights), light_scale=(1.0, 1.0)))


def test_default_is_on_for_the_new_regime_and_off_for_the_papers():
    """The third regime varies its appearance by default; the paper's two keep one view, as the paper."""
    assert BuildConfig(task=TASK, root="/tmp/x").vary_appearance is True
    assert BuildConfig(task="insertion", root="/tmp/x").vary_appearance is False
    assert BuildConfig(task="insertion", root="/tmp/x", vary_appearance=True).vary_appearance is True
    assert (
        BuildConfig.from_dict({**BuildConfig(task="transfer", root="/x").to_dict()}).vary_appearance is False
    )
    with pytest.raises(ValueError, match="vary_appearance must be true, false or null, got 'yes'"):
        BuildConfig(task=TASK, root="/tmp/x", vary_appearance="yes")


def _files(root, pattern):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.glob(pattern))}


def test_appearance_changes_the_video_and_nothing_else(tiny_dataset):
    """A varied and a fixed build of the same seed: the same parquet frames, the same physics and labels
    in the attempts table, which also records every appearance draw; different videos."""
    varied = tiny_dataset(TASK, seed=SEED, appearance=True)
    fixed = tiny_dataset(TASK, seed=SEED, appearance=False)
    assert _files(varied, "data/**/*.parquet") == _files(fixed, "data/**/*.parquet")
    videos_v, videos_f = _files(varied, "videos/**/*.mp4"), _files(fixed, "videos/**/*.mp4")
    assert videos_v.keys() == videos_f.keys() and videos_v
    assert all(videos_v[k] != videos_f[k] for k in videos_v)
    a_v = read_parquet(varied / "meta" / "attempts.parquet")
    a_f = read_parquet(fixed / "meta" / "attempts.parquet")
    added = [c for c in a_v.columns if c not in a_f.columns]
    assert added and all(c.startswith("appearance_") for c in added)
    assert not [c for c in a_f.columns if c.startswith("appearance_")]
    same = [c for c in a_f.columns if c != "physics_s"]
    assert a_v[same].equals(a_f[same])
    for _, row in a_v.iterrows():
        drawn = app.draw_appearance(SEED, int(row["attempt_index"]), 3).to_row()
        assert {k: row[k] for k in drawn} == drawn
    record = json.loads((varied / "meta" / "silentfail_build.json").read_text())
    assert record["config"]["vary_appearance"] is True


def test_tiny_bump_build_has_both_outcomes_and_labels_rederive(tiny_dataset):
    """The new regime's tiny build keeps a true success and a false success, and its gt_criteria applied
    to its outcome columns give its gt_success."""
    root = tiny_dataset(TASK, seed=SEED, appearance=True)
    attempts = read_parquet(root / "meta" / "attempts.parquet")
    kept = attempts[attempts["kept"]]
    assert set(kept["gt_success"]) == {True, False}
    assert set(kept.loc[~kept["gt_success"], "bump_kind"]) == {"strong"}
    criteria = json.loads((root / "meta" / "silentfail_build.json").read_text())["gt_criteria"]
    np.testing.assert_array_equal(labels_from_criteria(kept, criteria), kept["gt_success"].to_numpy(bool))


def test_same_seed_same_bytes(tiny_dataset):
    """A varied build made again, with one worker instead of two, writes the same video and data bytes."""
    two = tiny_dataset(TASK, seed=SEED, appearance=True)
    one = tiny_dataset(TASK, seed=SEED, appearance=True, workers=1)
    assert _files(one, "videos/**/*.mp4") == _files(two, "videos/**/*.mp4")
    assert _files(one, "data/**/*.parquet") == _files(two, "data/**/*.parquet")
