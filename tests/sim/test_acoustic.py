"""The paper's fleet over a real acoustic link (scenarios/acoustic*.toml)."""

from __future__ import annotations

import pytest

from fleet.runner import run
from shoal import messages as m
from shoal import scenario as sc
from tests.conftest import ROOT
from viz.analysis import analyze
from viz.mcap_io import read_recording

ACOUSTIC = ROOT / "scenarios" / "acoustic.toml"
ALOHA = ROOT / "scenarios" / "acoustic-aloha.toml"


@pytest.fixture(scope="module")
def tdma_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("acoustic") / "tdma.mcap"
    run(sc.load(ACOUSTIC), out)
    return analyze(read_recording(out)), read_recording(out)


def test_stamped_converges_at_v_l_over_the_acoustic_link(tdma_run):
    an, _ = tdma_run
    rep = an.report
    assert rep["speed"]["ratio_to_v_L"] == pytest.approx(1.0, abs=0.01)
    assert rep["coordination"]["worst_final"] < 0.1
    assert rep["coordination"]["worst_settle_1_s"] < 200


def test_delay_varies_frame_to_frame_and_tdma_has_no_collisions(tdma_run):
    an, rec = tdma_run
    ch = an.report["channel"]
    assert "collision" not in ch["dropped"] and "half_duplex" not in ch["dropped"]
    assert ch["dropped"].get("burst", 0) > 0                   # Gilbert-Elliott fading at work
    delays = sorted((e.t_rx_ns - e.t_tx_ns) * 1e-9 for _, e in rec.of_type(m.ChannelEvent)
                    if e.fate == "delivered")
    assert delays[-1] - delays[0] > 5.0                        # slot waits: 4.3 s to 14 s
    assert all(e.snr_db is not None and e.snr_db > 20 for _, e in rec.of_type(m.ChannelEvent)
               if e.fate == "delivered")


def test_remark6_with_its_fixed_guess_does_measurably_worse():
    res = run(sc.load(ACOUSTIC, ["coordination.law=remark6"]), None)
    assert res.mean_gamma_dot_last_fifth < 0.8 * 0.5           # measured: 0.26, 48 % slow
    stamped = run(sc.load(ACOUSTIC), None)
    assert stamped.mean_gamma_dot_last_fifth == pytest.approx(0.5, rel=0.01)


def test_aloha_loses_frames_that_tdma_delivers():
    aloha = run(sc.load(ALOHA), None)
    tdma = run(sc.load(ACOUSTIC), None)
    assert aloha.delivery_ratio < 0.5 * tdma.delivery_ratio     # measured 0.12 vs 0.85
