"""A build drawn with the simplified render model: the same data as with full meshes, a similar video."""

import json

import av
import numpy as np
import pandas as pd
import pytest

from silentfail.builder.build import build
from silentfail.builder.config import BuildConfig
from silentfail.builder.sim.render_model import HULL_BELOW_MM, MIN_SSIM, ssim
from silentfail.contract import ATTEMPTS_FILE, BUILD_RECORD_FILE
from silentfail.eval.data.schema import read_parquet


def _cfg(root, meshes):
    return BuildConfig(
        task="insertion",
        root=str(root),
        n_episodes=2,
        seed=0,
        image_size="96x128",
        workers=2,
        render_meshes=meshes,
    )


def _data_bytes(root):
    """Every frame table, byte for byte (meta/episodes also holds the images' statistics)."""
    return {str(f.relative_to(root)): f.read_bytes() for f in sorted(root.glob("data/*/*.parquet"))}


def _attempts(root):
    """The attempts table without its one timing column (``physics_s``, seconds each attempt took)."""
    return read_parquet(root / ATTEMPTS_FILE).drop(columns="physics_s")


def _frames(root):
    (video,) = sorted(root.glob("videos/*/*/*.mp4"))
    with av.open(str(video)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    roots = {m: tmp_path_factory.mktemp(m) / "ds" for m in ("simplified", "full", "hulls")}
    for meshes, root in roots.items():
        build(_cfg(root, meshes), progress=False)
    return roots


def test_simplified_meshes_change_the_video_only(builds):
    """Parquet data are identical whichever meshes drew the frames; frames differ but keep the SSIM bound."""
    assert _data_bytes(builds["simplified"]) == _data_bytes(builds["full"])
    pd.testing.assert_frame_equal(_attempts(builds["simplified"]), _attempts(builds["full"]))
    simplified, full = _frames(builds["simplified"]), _frames(builds["full"])
    assert len(simplified) == len(full) == 2 * 400
    picks = range(0, len(full), 100)
    assert any(not np.array_equal(simplified[i], full[i]) for i in picks)
    # Compared after h264 at CRF 23 on both sides, so the bound is the render model's own, not tighter.
    assert min(ssim(simplified[i], full[i]) for i in picks) >= MIN_SSIM - 0.01


def test_small_part_hulls_change_the_video_only(builds):
    """With the small parts as hulls the data are still byte for byte the full meshes', and the frames,
    different from both other builds', keep the SSIM bound against the full meshes'."""
    assert _data_bytes(builds["hulls"]) == _data_bytes(builds["full"])
    pd.testing.assert_frame_equal(_attempts(builds["hulls"]), _attempts(builds["full"]))
    hulls, simplified, full = (_frames(builds[m]) for m in ("hulls", "simplified", "full"))
    assert len(hulls) == len(full)
    picks = range(0, len(full), 100)
    assert any(not np.array_equal(hulls[i], full[i]) for i in picks)
    assert any(not np.array_equal(hulls[i], simplified[i]) for i in range(len(full)))
    assert min(ssim(hulls[i], full[i]) for i in picks) >= MIN_SSIM - 0.01


def test_the_build_record_names_the_meshes(builds):
    """meta/silentfail_build.json says which meshes drew the frames, in its config and its render entry."""
    for meshes, root in builds.items():
        record = json.loads((root / BUILD_RECORD_FILE).read_text())
        assert record["config"]["render_meshes"] == meshes
        assert record["render"]["meshes"] == meshes
    assert "key" in json.loads((builds["simplified"] / BUILD_RECORD_FILE).read_text())["render"]
    hulls = json.loads((builds["hulls"] / BUILD_RECORD_FILE).read_text())["render"]
    simplified = json.loads((builds["simplified"] / BUILD_RECORD_FILE).read_text())["render"]
    assert hulls["hull_below_mm"] == HULL_BELOW_MM and hulls["key"] != simplified["key"]
    assert "hull_below_mm" not in simplified


def test_full_meshes_and_hulls_together_are_refused_in_one_line(tmp_path, capsys):
    """`silentfail build --full-meshes --small-part-hulls` exits 2 with one line naming both; nothing is
    written."""
    from silentfail.cli.main import main

    root = tmp_path / "ds"
    code = main(["build", "--task", "transfer", "--root", str(root), "--full-meshes", "--small-part-hulls"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "--full-meshes and --small-part-hulls exclude each other" in err
    assert not root.exists()


def test_a_record_without_the_field_reads_as_full_meshes(tmp_path):
    """A build record written before render_meshes existed was drawn with full meshes, and resumes as such."""
    d = _cfg(tmp_path, "full").to_dict()
    d.pop("render_meshes")
    assert BuildConfig.from_dict(d).render_meshes == "full"
    with pytest.raises(ValueError, match="render_meshes must be one of"):
        _cfg(tmp_path, "coarse")
