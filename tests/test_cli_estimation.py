"""``radiomap simulate`` / ``radiomap estimate``: round trip on a tiny scene, file layouts, errors."""
import json

import numpy as np
import pytest

import radiomap as rm
from radiomap.channel import OFDMConfig, synthesise_ofdm
from radiomap.cli import main
from radiomap.estimation import PathEstimates
from radiomap.io import load_npz

C = 299_792_458.0


@pytest.fixture()
def files(tmp_path):
    scene = rm.Scene(name="tiny", frequency_hz=27.2e9)
    scene.add_base_station((0, 0, 10), array={"kind": "ura", "nx": 4, "nz": 4, "spacing_wl": 0.5})
    scene.add_trajectory([[30, 0, 1.5], [30, 10, 1.5]], array={"kind": "ue2x2", "spacing_wl": 0.5})
    folder = scene.save(tmp_path / "scene")
    P = 4
    tau = np.array([100e-9, 180e-9, 110e-9, 250e-9])
    ang = np.array([[0.3, -0.2], [-0.5, 0.1], [0.2, -0.25], [0.7, 0.0]])
    paths = rm.Paths(bs=np.zeros(P, np.int64), ue=np.array([0, 0, 1, 1]), order=np.zeros(P, np.int64), delay_s=tau,
                     length_m=tau * C, aod=ang, aoa=ang[:, ::-1].copy(), gain=np.array([1e-5, 4e-6j, 8e-6, -3e-6]),
                     points=np.full((P, 2, 3), np.nan), facets=np.full((P, 2), -1), objects=np.full((P, 2), -1),
                     scatterer=np.full(P, -1), image=np.full((P, 3), np.nan), frequency_hz=27.2e9,
                     bs_positions=[[0, 0, 10]], bs_rotations=np.eye(3)[None], ue_positions=[[30, 0, 1.5], [30, 10, 1.5]],
                     ue_rotations=np.stack([np.eye(3)] * 2), ue_trajectory=[0, 0], ue_times_s=[0.0, 1.0])
    pf = paths.save(tmp_path / "paths.npz")
    return folder, pf, paths, tmp_path


def test_simulate_estimate_round_trip(files, capsys):
    folder, pf, paths, tmp = files
    cfg = tmp / "c.toml"
    cfg.write_text("[ofdm]\nbandwidth_hz = 64e6\nsubcarrier_spacing_hz = 1e6\n")
    obs_f = tmp / "obs.npz"
    assert main(["simulate", str(folder), "--paths", str(pf), "--kind", "ofdm", "-o", str(obs_f), "--snr-db", "0",
                 "--seed", "3", "--config", str(cfg), "-q", "--dtype", "complex128"]) == 0
    d = load_npz(obs_f, "radiomap.observations")
    assert str(d["kind"]) == "ofdm" and d["Y"].shape == (2, 4, 4, 64)
    np.testing.assert_array_equal(d["links"], [[0, 0], [0, 1]])
    assert json.loads(str(d["arrays_json"]))[0]["nx"] == 4
    # same bytes as the library call with the same seed
    ref = synthesise_ofdm(paths, {"kind": "ura", "nx": 4, "nz": 4, "spacing_wl": 0.5},
                          OFDMConfig(bandwidth_hz=64e6, subcarrier_spacing_hz=1e6, noise="snr", snr_db=0.0),
                          rng=np.random.default_rng(3))
    np.testing.assert_array_equal(d["Y"], ref.Y)
    est_f = tmp / "est.npz"
    for method in ("esprit", "beamspace"):
        assert main(["estimate", str(obs_f), "-o", str(est_f), "--method", method, "-q", "--max-paths", "4"]) == 0
        e = PathEstimates.load(est_f)
        for ue in (0, 1):
            el = e.link(0, ue)
            tp = paths.link(0, ue)
            assert len(el) == 2, (method, ue)
            np.testing.assert_allclose(np.sort(el.delay_s), np.sort(tp.delay_s), atol=1.5e-9)
    out = capsys.readouterr().out
    assert "wrote" in out


def test_cir_and_errors(files, capsys):
    folder, pf, paths, tmp = files
    cir_f = tmp / "cir.npz"
    assert main(["simulate", str(folder), "--paths", str(pf), "--kind", "cir", "-o", str(cir_f), "--noise-free",
                 "-q"]) == 0
    d = load_npz(cir_f, "radiomap.observations")
    assert d["h"].shape == (2, 4, 400) and np.all(d["noise_var"] == 0)
    # estimation needs OFDM tensors
    assert main(["estimate", str(cir_f), "-o", str(tmp / "e.npz")]) == 2
    assert "OFDM" in capsys.readouterr().err
    assert not (tmp / "e.npz").exists()
    # --stride is an OFDM option
    assert main(["simulate", str(folder), "--paths", str(pf), "--kind", "cir", "--stride", "2", "-o",
                 str(tmp / "x.npz")]) == 2
    assert main(["estimate", str(tmp / "missing.npz"), "-o", str(tmp / "e.npz")]) == 2


def test_config_sections_registered(capsys):
    assert main(["config", "dump", "ofdm", "cir", "esprit", "beamspace"]) == 0
    out = capsys.readouterr().out
    for s in ("[ofdm]", "[cir]", "[esprit]", "[beamspace]", "subcarrier_stride", "max_paths"):
        assert s in out
