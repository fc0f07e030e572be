"""``fleet.trace``: a run's arrays hold what its recording holds, nav sample for nav sample."""

from __future__ import annotations

import numpy as np

from fleet.runner import run
from fleet.trace import collect, nav_times
from shoal import messages as m
from shoal import scenario as sc
from viz.mcap_io import read_recording


def test_nav_times_are_the_steps_a_vehicle_publishes_nav_at():
    # 3 Hz on a 50 ms grid: k / 3 s rounded up to the next step
    assert nav_times(50_000_000, 333_333_333, 2_000_000_000).tolist() == [
        0, 350_000_000, 700_000_000, 1_000_000_000, 1_350_000_000, 1_700_000_000]
    assert nav_times(50_000_000, 100_000_000, 500_000_000).tolist() == [0, 100_000_000, 200_000_000,
                                                                         300_000_000, 400_000_000]


def test_the_trace_equals_the_recording_with_a_nav_period_off_the_step_grid(paper_raw, tmp_path):
    scn = sc.from_raw(paper_raw, ["clock.duration_s=20", "clock.nav_rate_hz=3"])
    trace = collect(scn)
    run(scn, tmp_path / "run.mcap")
    rec = read_recording(tmp_path / "run.mcap")
    for j, vid in enumerate(trace.ids):
        navs = [n for _, n in rec.of_type(m.Nav) if n.vehicle_id == vid]
        assert [n.t_ns for n in navs] == trace.t_ns.tolist()
        # the recording is quantised at 1e-6 (gamma, metres); the trace is not
        assert np.max(np.abs(np.array([n.gamma for n in navs]) - trace.gamma[:, j])) <= 5e-7
        assert np.max(np.abs(np.array([n.position_m for n in navs]) - trace.position_m[:, j])) <= 5e-7
        assert [n.e_norm_m for n in navs] == trace.e_norm_m[:, j].tolist()
    fates = [(e.t_ns, e.src, e.dst, e.seq, e.t_tx_ns, e.fate, e.reason, e.t_rx_ns)
             for _, e in rec.of_type(m.ChannelEvent)]
    assert sorted(fates) == sorted(trace.fates) and len(fates) > 50
