"""``[ocean]`` and ``channel.propagation = "bellhop"``: bad input exits 2 with one line naming
the key; the table is cached, and the same bit for bit whether built or read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleet.cli import main
from netem import bellhop
from shoal import scenario as sc

ROOT = Path(__file__).resolve().parents[2]
SHALLOW = ROOT / "scenarios" / "shallow-bellhop.toml"


def _cli(tmp_path, capsys, *sets) -> tuple[int, list[str]]:
    argv = ["sim", str(SHALLOW), "--out", str(tmp_path / "x.mcap"), "--quiet"]
    for s in sets:
        argv += ["--set", s]
    rc = main(argv)
    return rc, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("sets, key, problem", [
    (["ocean.profile.depth_m=[0.0, 10.0, 15.0, 12.0, 25.0, 30.0, 50.0, 100.0]"],
     "ocean.profile.depth_m[3]", "increase strictly"),
    (["vehicle.auv3.start_position_m=[4505.0, -20.0, 120.0]"], "vehicle.auv3.start_position_m",
     "below the sea floor"),
    (["vehicle.auv2.path_offset_m=[1500.0, 0.0, 90.0]",
      "vehicle.auv2.start_position_m=[1505.0, -15.0, 90.0]"],
     "vehicle.auv2.path", "below the sea floor"),
    (["ocean.table.frequency_khz=12.0"], "ocean.table.frequency_khz", "outside the modem's band"),
    (["ocean.profile.temperature_c=[22.0, 21.0]"], "ocean.profile.temperature_c", "values for 8 depths"),
])
def test_bad_ocean_exits_2_naming_the_key(tmp_path, capsys, sets, key, problem):
    rc, err = _cli(tmp_path, capsys, *sets)
    assert rc == 2
    assert len(err) == 1, err
    assert err[0].startswith(f"error: {key}:") or f" {key}:" in err[0] or err[0].startswith(key), err[0]
    assert problem in err[0]


def test_without_pelagic_bellhop_names_the_extra(tmp_path, capsys, without_pelagic):
    without_pelagic()
    rc, err = _cli(tmp_path, capsys)
    assert rc == 2 and len(err) == 1, err
    assert "channel.propagation" in err[0] and "pip install 'shoal[bellhop]'" in err[0]


def test_the_table_is_cached_and_identical_when_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("SHOAL_CACHE_DIR", str(tmp_path))
    scn = sc.load(SHALLOW, ["ocean.table.max_range_m=1000.0", "ocean.table.depth_step_m=20.0",
                            "ocean.table.range_step_m=50.0"])
    bellhop._MEMO.clear()
    built = bellhop.table_for(scn.ocean, scn.channel.modem)
    assert not built.cached
    assert len(list((tmp_path / "bellhop").glob("*.npz"))) == 1
    bellhop._MEMO.clear()
    read = bellhop.table_for(scn.ocean, scn.channel.modem)
    bellhop._MEMO.clear()
    rebuilt = bellhop.table_for(scn.ocean, scn.channel.modem, use_cache=False)
    assert read.cached and read.key == built.key
    for q in bellhop.QUANTITIES:
        assert np.array_equal(built[q], read[q]) and np.array_equal(built[q], rebuilt[q]), q
    # what the table depends on changes its key
    other = sc.load(SHALLOW, ["ocean.table.max_range_m=1000.0", "ocean.table.depth_step_m=20.0",
                              "ocean.table.range_step_m=50.0", "ocean.bottom.c_mps=1700.0"])
    assert bellhop.table_key(other.ocean, other.channel.modem)[0] != built.key
    # per frame: beyond the table nothing arrives; within it, first arrival ~ r / c
    assert built.lookup(40.0, 40.0, 1001.0) is None
    _, _, first = built.lookup(40.0, 40.0, 800.0)
    assert 800.0 / 1530.0 < first < 800.0 / 1480.0
