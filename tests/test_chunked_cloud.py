"""Chunked clouds (folder of x-y tiles + manifest) and the tiled DBSCAN / `radiomap map --scheduler` on them."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from radiomap.mapping import MapConfig, Mapper, RadioCloud
from radiomap.mapping.chunked import MANIFEST, ChunkedCloud, ChunkedCloudWriter, with_attribute, write_chunked
from radiomap.mapping.cloud import CloudError
from radiomap.mapping.clustering import dbscan_grid
from radiomap.mapping.streaming import convert_to_chunks, iter_cloud_batches
from radiomap.mapping.tiled import dbscan_chunked, map_tiled


def _cloud(seed: int = 3, n: int = 6000) -> RadioCloud:
    """Blobs (clusters across tile borders), sparse clutter (noise and border points), one NaN point; shuffled."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-60, 60, (12, 3)) * [1, 1, 0.2]
    p = np.concatenate([centres[rng.integers(0, 12, n)] + rng.normal(0, 2.0, (n, 3)),
                        rng.uniform(-70, 70, (n // 4, 3)) * [1, 1, 0.2], [[np.nan, 0, 0]]])
    p = p[rng.permutation(len(p))]
    m = len(p)
    return RadioCloud(p, bs=np.arange(m) % 4, power_db=rng.normal(size=m), ue_position=rng.normal(size=(m, 3)))


def _same(a: RadioCloud, b: RadioCloud) -> None:
    assert np.array_equal(a.points, b.points, equal_nan=True)
    assert a.attributes == b.attributes
    for k in a.attributes:
        assert a.attr(k).dtype == b.attr(k).dtype and np.array_equal(a.attr(k), b.attr(k)), k


def test_round_trip_keeps_points_attributes_and_order(tmp_path):
    c = _cloud()
    cc = write_chunked(c, tmp_path / "cc", tile_m=12.0, batch_points=1777)
    assert len(cc) == len(c) and len(cc.tiles) > 20
    assert sum(t.key is None for t in cc.tiles) == 1  # the NaN point's tile
    _same(cc.load(), c)
    # the same cloud in other batches gives the same bytes (fixed zip timestamps, tiles sorted by index)
    cc2 = write_chunked(c, tmp_path / "cc2", tile_m=12.0, batch_points=5000)
    assert (tmp_path / "cc" / MANIFEST).read_bytes() == (tmp_path / "cc2" / MANIFEST).read_bytes()
    assert cc2.tiles == cc.tiles
    # tiles hold their own x-y squares only
    for k, t in enumerate(cc.tiles):
        if t.key is not None:
            _, p, _ = cc.read(k, attributes=False)
            assert np.array_equal(np.unique(np.floor(p[:, :2] / 12.0).astype(int), axis=0), [list(t.key)])


def test_empty_cloud_and_writer_checks(tmp_path):
    cc = write_chunked(RadioCloud(), tmp_path / "empty")
    assert len(cc) == 0 and cc.tiles == [] and len(cc.load()) == 0
    assert dbscan_chunked(cc).shape == (0,)
    with pytest.raises(CloudError, match="tile_m"):
        ChunkedCloudWriter(tmp_path / "x", tile_m=0.0)
    with pytest.raises(CloudError, match="exists"):
        with ChunkedCloudWriter(tmp_path / "empty"):
            pass


def test_partial_write_leaves_no_folder(tmp_path):
    target = tmp_path / "cc"
    with pytest.raises(CloudError, match="every batch needs the attributes"):
        with ChunkedCloudWriter(target, tile_m=10.0) as w:
            w.append(np.zeros((5, 3)), bs=np.zeros(5, int))
            w.append(np.ones((5, 3)), power_db=np.zeros(5))  # another attribute set: refused mid-write
    assert not target.exists() and os.listdir(tmp_path) == []
    with pytest.raises(KeyboardInterrupt):  # an interrupted run
        with ChunkedCloudWriter(target, tile_m=10.0) as w:
            w.append(np.zeros((5, 3)))
            raise KeyboardInterrupt
    assert os.listdir(tmp_path) == []
    # a failure while the tiles are merged (the last step) also leaves nothing, and an old folder intact
    write_chunked(_cloud(n=400), target, tile_m=10.0)
    before = (target / MANIFEST).read_bytes()
    w = ChunkedCloudWriter(target, tile_m=10.0, overwrite=True)
    with pytest.raises(CloudError, match="00000000.npz: not a readable tile npz"):
        with w:
            w.append(np.zeros((5, 3)))
            next((w._tmp / "parts").iterdir()).write_bytes(b"junk")
    assert (target / MANIFEST).read_bytes() == before and sorted(os.listdir(tmp_path)) == ["cc"]


def test_damaged_or_missing_tiles_raise_naming_the_file(tmp_path):
    cc = write_chunked(_cloud(n=2000), tmp_path / "cc", tile_m=15.0)
    t = cc.tiles[3]
    f = tmp_path / "cc" / t.xyz
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(CloudError, match=rf"{t.xyz}: SHA-256 .* damaged"):
        cc.load()
    with pytest.raises(CloudError, match=t.xyz):
        dbscan_chunked(cc, 2.5, 5)
    f.write_bytes(bytes(data[:-10]))
    with pytest.raises(CloudError, match=rf"{t.xyz}: tile file holds \d+ bytes"):
        cc.read(3)
    f.unlink()
    with pytest.raises(CloudError, match=rf"{t.xyz}: tile file listed in .*manifest.json is missing"):
        cc.read(3)
    (tmp_path / "cc" / cc.tiles[5].attr).unlink()
    with pytest.raises(CloudError, match=rf"{cc.tiles[5].attr}: tile file listed"):
        cc.read(5)
    cc.read(5, attributes=False)  # geometry alone is still readable


def test_malformed_manifests_raise_naming_the_field(tmp_path):
    write_chunked(_cloud(n=500), tmp_path / "cc", tile_m=20.0)
    m = tmp_path / "cc" / MANIFEST
    good = json.loads(m.read_text())
    cases = [({"format": "other"}, "expected format"), ({"n_points": 5}, "the tiles hold"),
             ({"tile_m": -1}, "'tile_m' must be"), ({"attributes": {"a b": {}}}, "identifier name")]
    for change, msg in cases:
        m.write_text(json.dumps({**good, **change}))
        with pytest.raises(CloudError, match=msg):
            ChunkedCloud(tmp_path / "cc")
    bad = json.loads(json.dumps(good))
    bad["tiles"][0]["files"]["xyz"]["name"] = "../../etc/passwd"
    m.write_text(json.dumps(bad))
    with pytest.raises(CloudError, match=r"tiles\[0\]: files.xyz needs a tile file"):
        ChunkedCloud(tmp_path / "cc")
    m.write_text("{not json")
    with pytest.raises(CloudError, match="manifest.json: malformed JSON"):
        ChunkedCloud(tmp_path / "cc")
    m.unlink()
    with pytest.raises(CloudError, match="manifest not found"):
        ChunkedCloud(tmp_path / "cc")


@pytest.mark.parametrize("suffix", [".npz", ".ply"])
def test_convert_streams_files_in_batches(tmp_path, suffix):
    c = _cloud(n=3000)
    src = c.save(tmp_path / f"c{suffix}")
    sizes = [len(b) for b in iter_cloud_batches(src, 1000)]
    assert sizes == [1000] * 3 + [len(c) - 3000]
    cc = convert_to_chunks(src, tmp_path / "cc", tile_m=9.0, batch_points=1000)
    got = cc.load()
    assert np.array_equal(got.points, c.points, equal_nan=True)
    assert np.array_equal(got.attr("bs"), c.attr("bs"))
    # PLY stores floats as written (float64): exact
    assert np.array_equal(got.attr("ue_position"), c.attr("ue_position"))


def test_chunked_dbscan_equals_single_machine_labels(tmp_path):
    c = _cloud(n=3000)
    ref = dbscan_grid(c.points, 2.5, 5)
    assert ref.max() >= 5 and (ref < 0).any()
    for tile_m in (4.0, 40.0):  # tiles narrower than the 2-eps halo too
        cc = write_chunked(c, tmp_path / f"cc{tile_m}", tile_m=tile_m)
        assert np.array_equal(dbscan_chunked(cc, 2.5, 5, scheduler="sync"), ref), tile_m
    # labels written back tile by tile
    out = with_attribute(cc, "label", ref, tmp_path / "labelled")
    assert np.array_equal(out.load().attr("label")[:, 0], ref)
    with pytest.raises(CloudError, match="source cloud's folder"):
        with_attribute(cc, "label", ref, cc.folder)


def test_mapper_labels_keyword_checks_its_input():
    pts = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(ValueError, match=r"labels must be \(50,\) integers"):
        Mapper(MapConfig(occlusion=False))(pts, labels=np.zeros(49, int))
    with pytest.raises(ValueError, match="labels must be"):
        Mapper(MapConfig(occlusion=False))(pts, labels=np.zeros(50))


def test_map_tiled_api_on_a_chunked_cloud_equals_mapper(tmp_path):
    c = _cloud(seed=6, n=3000)
    cfg = MapConfig(eps_m=2.5, occlusion=False)
    ref = Mapper(MapConfig(eps_m=2.5, occlusion=False, backend="grid"))(c)
    write_chunked(c, tmp_path / "cc", tile_m=15.0)
    res = map_tiled(tmp_path / "cc", cfg, scheduler="sync")
    assert res.backend == "tiled"
    assert np.array_equal(res.labels, ref.labels) and np.array_equal(res.kept, ref.kept)
    assert res.n_elements == ref.n_elements


def test_convert_refuses_truncated_or_foreign_files_naming_them(tmp_path):
    src = _cloud(n=400).save(tmp_path / "c.ply")
    data = src.read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-100])
    with pytest.raises(ValueError, match=r"cut.ply: .*truncated"):
        convert_to_chunks(tmp_path / "cut.ply", tmp_path / "cc")
    np.savez(tmp_path / "other.npz", points=np.zeros((3, 3)))
    with pytest.raises(CloudError, match="other.npz: not a radiomap cloud npz"):
        convert_to_chunks(tmp_path / "other.npz", tmp_path / "cc")
    assert not (tmp_path / "cc").exists() and sorted(os.listdir(tmp_path)) == ["c.ply", "cut.ply", "other.npz"]
