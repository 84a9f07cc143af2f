"""SO(3) bin grids: the Hopf grid against the authors' published points, HEALPix against healpy's
documented values, spacing figures against the spec, and the rotation_bins stage end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from shapepose.compose import compose_params
from shapepose.errors import DataError
from shapepose.geometry.so3_grid import (SUPER_FIBONACCI_PSI, bin_quaternions, bins_file,
                                         healpix_pix2ang_nested, nearest_neighbour_spacing,
                                         read_bins, rotation_bins, spacing_stats, write_bins)

ROOT = Path(__file__).resolve().parents[1]
# specs/ref/hopf_h32.points: the output of Yershova et al.'s software for 32 points (count line, then
# w x y z per line), copied here so that the test runs from a bare checkout.
REF_H32 = """\
32
0.6830127018922194	0.1830127018922193	-0.6830127018922193	-0.1830127018922193
-0.1830127018922194	0.6830127018922194	0.183012701892219	-0.6830127018922194
0.5000000000000001	0.5	-0.5000000000000001	-0.4999999999999999
-0.5	0.5000000000000001	0.4999999999999999	-0.5000000000000001
0.1830127018922193	0.6830127018922194	-0.1830127018922192	-0.6830127018922193
-0.6830127018922193	0.1830127018922195	0.6830127018922193	-0.1830127018922192
0.6830127018922194	0.1830127018922193	0.6830127018922193	0.1830127018922193
-0.1830127018922194	0.6830127018922194	-0.1830127018922194	0.6830127018922193
0.5000000000000001	0.5	0.5	0.4999999999999999
-0.5	0.5000000000000001	-0.4999999999999999	0.5
0.1830127018922193	0.6830127018922194	0.1830127018922193	0.6830127018922193
-0.6830127018922193	0.1830127018922195	-0.6830127018922192	0.1830127018922195
0.8817656065588988	0.236268382190996	-0.3535533905932738	0.2041241452319315
-0.2362683821909961	0.8817656065588988	-0.2041241452319314	-0.3535533905932739
0.6454972243679028	0.6454972243679027	-0.4082482904638631	4.999599621739489e-17
-0.6454972243679027	0.6454972243679028	-7.499399432609232e-17	-0.4082482904638631
0.236268382190996	0.8817656065588988	-0.3535533905932738	-0.2041241452319316
-0.8817656065588987	0.2362683821909962	0.2041241452319312	-0.353553390593274
0.3943375672974064	0.1056624327025935	0.7905694150420947	-0.4564354645876388
-0.1056624327025936	0.3943375672974064	0.4564354645876382	0.790569415042095
0.2886751345948129	0.2886751345948128	0.9128709291752769	-2.235888922898346e-16
-0.2886751345948128	0.2886751345948129	2.794861153622933e-16	0.9128709291752769
0.1056624327025935	0.3943375672974064	0.7905694150420949	0.4564354645876385
-0.3943375672974064	0.1056624327025937	-0.4564354645876377	0.7905694150420953
0.3943375672974064	0.1056624327025935	-0.7905694150420949	0.4564354645876384
-0.1056624327025936	0.3943375672974064	-0.4564354645876382	-0.790569415042095
0.2886751345948129	0.2886751345948128	-0.9128709291752769	1.117944461449173e-16
-0.2886751345948128	0.2886751345948129	-1.676916692173759e-16	-0.9128709291752769
0.1056624327025935	0.3943375672974064	-0.7905694150420949	-0.4564354645876386
-0.3943375672974064	0.1056624327025937	0.4564354645876378	-0.7905694150420952
0.8817656065588988	0.236268382190996	0.3535533905932737	-0.2041241452319317
-0.2362683821909961	0.8817656065588988	0.2041241452319315	0.3535533905932739
"""
REF_H32_FILE = ROOT.parent / "shared" / "specs" / "ref" / "hopf_h32.points"


def _vec(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def test_healpix_nested_matches_healpy_documented_values() -> None:
    # healpy docs: pix2vec(16, 1504) (RING) with ring2nest(16, 1504) = 1130.
    np.testing.assert_allclose(_vec(*healpix_pix2ang_nested(16, np.array([1130])))[0],
                               [0.99879545620517241, 0.049067674327418015, 0.0], atol=1e-12)
    # healpy docs: pix2vec(1, 11); at N_side = 1 ring and nested numbers coincide.
    np.testing.assert_allclose(_vec(*healpix_pix2ang_nested(1, np.array([11])))[0],
                               [0.52704628, -0.52704628, -0.66666667], atol=1e-8)
    # healpy docs: nest2ring(2, arange(48)). Ring order = north to south, then by longitude.
    theta, phi = healpix_pix2ang_nested(2, np.arange(48))
    order = np.lexsort((phi, -np.round(np.cos(theta), 12)))
    ring = np.empty(48, dtype=int)
    ring[order] = np.arange(48)
    assert ring.tolist() == [13, 5, 4, 0, 15, 7, 6, 1, 17, 9, 8, 2, 19, 11, 10, 3, 28, 20, 27, 12, 30,
                             22, 21, 14, 32, 24, 23, 16, 34, 26, 25, 18, 44, 37, 36, 29, 45, 39, 38, 31,
                             46, 41, 40, 33, 47, 43, 42, 35]


@pytest.mark.parametrize("nside", [2, 4, 8])
def test_healpix_nested_children_lie_in_their_parent(nside: int) -> None:
    children = _vec(*healpix_pix2ang_nested(nside, np.arange(12 * nside**2)))
    parents = _vec(*healpix_pix2ang_nested(nside // 2, np.arange(3 * nside**2)))
    assert (np.argmax(children @ parents.T, axis=1) == np.arange(12 * nside**2) // 4).all()
    z, counts = np.unique(np.round(children[:, 2], 12), return_counts=True)
    assert len(z) == 4 * nside - 1 and counts.sum() == 12 * nside**2


def test_healpix_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="power of two"):
        healpix_pix2ang_nested(3, np.arange(3))
    with pytest.raises(ValueError, match=r"\[0, 12\)"):
        healpix_pix2ang_nested(1, np.array([12]))


def test_hopf_32_matches_the_authors_points() -> None:
    if REF_H32_FILE.is_file():
        assert REF_H32_FILE.read_text() == REF_H32
    lines = REF_H32.splitlines()
    ref = np.loadtxt(lines[1:])
    assert int(lines[0]) == 32 and ref.shape == (32, 4)
    q = bin_quaternions(32, "hopf")
    diff = np.minimum(np.abs(q - ref).max(axis=1), np.abs(q + ref).max(axis=1))
    assert diff.max() < 1e-12


@pytest.mark.parametrize("method,n", [("hopf", 1), ("hopf", 8), ("hopf", 32), ("hopf", 72),
                                      ("hopf", 576), ("super_fibonacci", 1), ("super_fibonacci", 7),
                                      ("super_fibonacci", 100)])
def test_bins_are_rotations(method: str, n: int) -> None:
    R = rotation_bins(n, method)
    assert R.shape == (n, 3, 3) and R.dtype == np.float64
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    q = bin_quaternions(n, method)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    # No two bins are the same rotation.
    if n > 1:
        assert nearest_neighbour_spacing(R).min() > np.deg2rad(1.0)


def test_one_bin_is_the_identity() -> None:
    for method in ("hopf", "super_fibonacci"):
        np.testing.assert_array_equal(rotation_bins(1, method), np.eye(3)[None])


def test_hopf_prefixes_are_nested() -> None:
    base = rotation_bins(72)
    for n in (2, 8, 16, 32, 50):
        np.testing.assert_array_equal(rotation_bins(n), base[:n])


def test_hopf_spacing_matches_the_spec() -> None:
    s16 = spacing_stats(rotation_bins(16), n_random=2000)
    assert s16["nn_spacing_deg"]["min"] == pytest.approx(60.0, abs=1e-6)
    s32 = spacing_stats(rotation_bins(32), n_random=5000)
    assert 55.0 <= s32["nn_spacing_deg"]["mean"] <= 62.0
    assert s32["nn_spacing_deg"]["mean"] == pytest.approx(58.9, abs=0.05)
    assert s32["nn_spacing_deg"]["min"] == pytest.approx(58.3, abs=0.05)
    assert s32["random_to_nearest_deg"]["mean"] == pytest.approx(41.0, abs=1.5)
    s72 = spacing_stats(rotation_bins(72), n_random=5000)
    assert s72["nn_spacing_deg"]["mean"] == pytest.approx(58.8, abs=0.05)
    assert s72["random_to_nearest_deg"]["mean"] == pytest.approx(28.0, abs=1.0)
    assert s72["random_to_nearest_deg"]["max"] <= 60.0
    s576 = spacing_stats(rotation_bins(576), n_random=5000)
    assert 27.0 <= s576["nn_spacing_deg"]["mean"] <= 31.0
    assert s576["random_to_nearest_deg"]["mean"] == pytest.approx(14.0, abs=1.0)


def test_spacing_stats_is_exact_and_seeded() -> None:
    R = rotation_bins(32)
    nn = np.rad2deg(nearest_neighbour_spacing(R))
    # Brute force with scipy's relative-rotation angle.
    rot = Rotation.from_matrix(R)
    full = np.array([[(rot[i].inv() * rot[j]).magnitude() for j in range(32)] for i in range(32)])
    np.fill_diagonal(full, np.inf)
    np.testing.assert_allclose(nn, np.rad2deg(full.min(axis=1)), atol=1e-9)
    a, b = spacing_stats(R, n_random=500, seed=3), spacing_stats(R, n_random=500, seed=3)
    assert a == b and a["n"] == 32
    assert spacing_stats(R, n_random=500, seed=4) != a
    one = spacing_stats(rotation_bins(1), n_random=500)
    assert one["nn_spacing_deg"]["mean"] is None and 90.0 < one["random_to_nearest_deg"]["mean"] < 180.0


def test_super_fibonacci_any_n_and_well_spread() -> None:
    assert SUPER_FIBONACCI_PSI**4 == pytest.approx(SUPER_FIBONACCI_PSI + 4, abs=1e-12)
    for n in (2, 3, 33, 500):
        assert rotation_bins(n, "super_fibonacci").shape == (n, 3, 3)
    s = spacing_stats(rotation_bins(576, "super_fibonacci"), n_random=3000)
    assert s["random_to_nearest_deg"]["max"] < 35.0


@pytest.mark.parametrize("n", [0, 73, 100, 575, 1000])
def test_unsupported_hopf_counts_name_the_supported_values(n: int) -> None:
    with pytest.raises(ValueError, match=r"1 to 72.*576, 4608"):
        rotation_bins(n, "hopf")


def test_unknown_method_is_an_error() -> None:
    with pytest.raises(ValueError, match="super_fibonacci"):
        rotation_bins(8, "icosahedral")
    with pytest.raises(ValueError, match="any N >= 1"):
        rotation_bins(0, "super_fibonacci")


def _stage_dir(tmp_path: Path) -> Path:
    OmegaConf.save(OmegaConf.create(compose_params(["profile=smoke"], conf_dir=ROOT / "conf")),
                   tmp_path / "params.yaml")
    return tmp_path


def test_stage_writes_bins_and_metrics(tmp_path: Path) -> None:
    cwd = _stage_dir(tmp_path)
    run = subprocess.run([sys.executable, str(ROOT / "stages" / "rotation_bins.py"), "8"], cwd=cwd,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    bins = np.load(cwd / "data" / "bins" / "so3_8.npy")
    np.testing.assert_array_equal(bins, rotation_bins(8, "hopf"))
    metrics = json.loads((cwd / "metrics" / "bins" / "8.json").read_text())
    assert metrics["method"] == "hopf" and metrics["n"] == 8
    assert metrics["nn_spacing_deg"]["min"] == pytest.approx(60.0, abs=1e-6)
    assert set(metrics["random_to_nearest_deg"]) == {"mean", "max"}
    assert sorted(p.name for p in (cwd / "data" / "bins").iterdir()) == ["so3_8.npy"]


def test_stage_rejects_unsupported_count(tmp_path: Path) -> None:
    cwd = _stage_dir(tmp_path)
    run = subprocess.run([sys.executable, str(ROOT / "stages" / "rotation_bins.py"), "100"], cwd=cwd,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "576" in run.stderr and "Traceback" not in run.stderr
    assert not (cwd / "data" / "bins").exists() or not any((cwd / "data" / "bins").iterdir())


def test_bins_files_round_trip_and_bad_files_are_named(tmp_path: Path) -> None:
    bins = rotation_bins(8, "hopf")
    assert write_bins(tmp_path, bins) == bins_file(tmp_path, 8) == tmp_path / "so3_8.npy"
    np.testing.assert_array_equal(read_bins(tmp_path, 8), bins)
    with pytest.raises(DataError, match=r"so3_32\.npy: missing \(run the rotation_bins@32 stage"):
        read_bins(tmp_path, 32)
    np.save(tmp_path / "so3_8.npy", bins[:4])
    with pytest.raises(DataError, match=r"so3_8\.npy: shape \(4, 3, 3\); expected \(8, 3, 3\)"):
        read_bins(tmp_path, 8)
    np.save(tmp_path / "so3_8.npy", bins * 2)
    with pytest.raises(DataError, match=r"so3_8\.npy: expected rotation matrices"):
        read_bins(tmp_path, 8)
