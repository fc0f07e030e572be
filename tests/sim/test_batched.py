"""The batched engine (``fleet.batched``) against the scalar one (``fleet.trace.collect``):
every run of a batch gives the trace its scalar run gives. gamma and positions within 1e-9
at every nav instant (the arithmetic is the same, so in practice they are equal to the
bit), the published |e| equal, every fate equal in content and order, the final gamma
and the frame count equal. A run that diverges stops alone and says why."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from agents.vehicle import DivergedError
from fleet.batched import run_batch, unsupported
from fleet.trace import collect
from shoal import scenario as sc
from tests.conftest import PAPER, ROOT

pytestmark = pytest.mark.slow          # a long run: `make check` leaves it out

try:
    import numba  # noqa: F401
    KERNELS = ["numpy", "numba"]
except ImportError:        # the numpy kernel alone (numba is the optional shoal[fast] extra)
    KERNELS = ["numpy"]
DEFAULT = KERNELS[-1]


def assert_same(scalar, batched, exact: bool = False) -> None:
    """``exact``: to the bit (numba's kernel calls libm as the scalar engine does; numpy's
    sin and cos are libm's on this machine too, but need not be everywhere)."""
    assert batched.engine == "batched" and batched.error is None
    assert batched.ids == scalar.ids and batched.hears == scalar.hears
    np.testing.assert_array_equal(batched.t_ns, scalar.t_ns)
    assert scalar.gamma.shape == batched.gamma.shape
    # every nav sample is there, in both (a nav period off the step grid: at the step after)
    for a in (scalar.gamma, batched.gamma, scalar.position_m, batched.position_m, scalar.e_norm_m):
        assert not np.isnan(a).any()
    assert np.max(np.abs(batched.gamma - scalar.gamma)) <= 1e-9
    assert np.max(np.abs(batched.position_m - scalar.position_m)) <= 1e-9
    np.testing.assert_array_equal(batched.e_norm_m, scalar.e_norm_m)
    assert batched.fates == scalar.fates
    assert batched.frames_sent == scalar.frames_sent
    assert batched.final_gamma.keys() == scalar.final_gamma.keys()
    assert all(abs(batched.final_gamma[k] - v) <= 1e-9 for k, v in scalar.final_gamma.items())
    assert batched.duration_s == scalar.duration_s
    if exact:
        np.testing.assert_array_equal(batched.gamma, scalar.gamma)
        np.testing.assert_array_equal(batched.position_m, scalar.position_m)
        assert batched.final_gamma == scalar.final_gamma


def test_the_paper_over_1000_s_is_the_scalar_run():
    scn = sc.load(PAPER)
    scalar = collect(scn)
    [batched] = run_batch([scn], kernel=DEFAULT)
    assert_same(scalar, batched, exact=DEFAULT == "numba")
    assert len(scalar.fates) == 8000 and {f[6] for f in scalar.fates} == {None, "outage"}


def _four_all_to_all(raw: dict) -> dict:
    """Four vehicles each hearing the three others, listed against id order (the scalar sums
    its neighbours in the order it first heard them, not as listed: with three terms the
    order can change the last bit, when the gammas span binades: differences of gammas
    within one binade are multiples of its ulp and sum exactly), two on lines, two on the
    helix."""
    raw["paths"]["east"] = {"kind": "line", "origin_m": [0.0, 30.0, 0.0], "direction": [0.15, 0.0, 0.0]}
    raw["vehicle"].append({"id": "auv4", "path": "east", "start_position_m": [2.0, 25.0, 0.0],
                           "gamma0": 20.0, "hears": []})
    raw["vehicle"][0]["gamma0"] = 140.0
    raw["vehicle"][0]["path"] = "east"
    raw["vehicle"][0]["path_offset_m"] = [0.0, 5.0, 0.0]
    ids = [v["id"] for v in raw["vehicle"]]
    for v in raw["vehicle"]:
        v["hears"] = [i for i in reversed(ids) if i != v["id"]]
    return raw


def _mixed(paper_raw) -> list[sc.Scenario]:
    base = ["clock.duration_s=40"]
    four = _four_all_to_all(copy.deepcopy(paper_raw))
    return [
        sc.from_raw(paper_raw, [*base, "coordination.law=eq6", "channel.latency_s=0", "seed=3"]),
        sc.from_raw(paper_raw, [*base, "coordination.law=stamped", "channel.latency_s=0.37",
                                "channel.propagation=true", "coordination.broadcast_jitter_s=0.3",
                                "channel.bernoulli.p=0.3", "seed=4"]),
        sc.from_raw(paper_raw, [*base, "channel.outage.down_fraction=0", "channel.latency_s=1.0",
                                "channel.burst={p_gb_per_s=0.2, p_bg_per_s=0.5, loss_good=0.05}",
                                "vehicle.auv1.broadcast_offset_s=0.1", "coordination.k=0.3"]),
        sc.from_raw(paper_raw, [*base, "clock.duration_s=23.4", "clock.dt_s=0.1", "clock.nav_rate_hz=3",
                                'channel.outage_windows=[{start_s=5.0, end_s=15.0, links=[["auv2","auv1"]]}]',
                                'channel.outage.links=[["auv1","auv2"],["auv3","auv2"]]',
                                "coordination.stale_after_s=20", "channel.latency_s=0.5"]),
        sc.from_raw(four, [*base, "channel.latency_s=0.2", "channel.propagation=true",
                           "channel.max_range_m=30", "coordination.broadcast_jitter_s=0.4",
                           "channel.bernoulli.p=0.2",
                           "coordination.law=stamped", "seed=9"]),
        sc.from_raw(four, [*base, "clock.duration_s=31", "channel.outage.period_s=3.0",
                           "channel.outage.phase_s=1.2", "coordination.law=remark6"]),
    ]


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_batch_mixing_laws_channels_paths_and_clocks_gives_each_run_its_scalar_trace(paper_raw, kernel):
    scns = _mixed(paper_raw)
    batched = run_batch(scns, kernel=kernel)
    assert len(batched) == len(scns)
    reasons = set()
    for scn, tr in zip(scns, batched, strict=True):
        scalar = collect(scn)
        assert_same(scalar, tr, exact=kernel == "numba")
        reasons |= {f[6] for f in scalar.fates}
    # the batch exercised every drop the batched engine decides, and deliveries
    assert reasons == {None, "outage", "bernoulli", "burst", "out_of_range"}
    assert len({tr.wall_s for tr in batched}) == 1 and batched[0].wall_s > 0


@pytest.mark.parametrize("override, key", [
    ("channel.arq={}", "channel.arq"),
    ("channel.fragment=true", "channel.fragment"),
    ('paths.helix={kind="waypoints", points_m=[[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]]}', "paths.helix"),
])
def test_what_the_batched_engine_does_not_run_is_named(paper_raw, override, key):
    assert unsupported(sc.from_raw(paper_raw)) is None
    scn = sc.from_raw(paper_raw, [override, "clock.duration_s=10"])
    why = unsupported(scn)
    assert why is not None and why.startswith(key + ":") and "\n" not in why
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        run_batch([sc.from_raw(paper_raw, ["clock.duration_s=10"]), scn])


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_diverging_run_stops_alone_and_says_why(paper_raw, kernel):
    base = ["clock.duration_s=20"]
    scns = [sc.from_raw(paper_raw, [*base, "seed=1"]),
            # a vehicle of 1 g surging with 10 N: RK4 at dt 0.05 s cannot hold it
            sc.from_raw(paper_raw, [*base, "vehicle.auv2.params.m11=0.001"]),
            sc.from_raw(paper_raw, [*base, "seed=2", "coordination.law=eq6"])]
    good0, bad, good2 = run_batch(scns, kernel=kernel)
    with pytest.raises(DivergedError) as err:
        collect(scns[1])
    assert bad.error == str(err.value)
    assert bad.error.startswith("auv2 diverged at t = 0.05 s: |v| [m/s] = ")
    assert bad.final_gamma == {} and not np.isnan(bad.gamma[0]).any() and np.isnan(bad.gamma[1:]).all()
    assert_same(collect(scns[0]), good0)
    assert_same(collect(scns[2]), good2)


@pytest.mark.parametrize("kernel", KERNELS)
def test_event_triggered_runs_in_a_batch_beside_periodic_ones_give_their_scalar_traces(paper_raw, kernel):
    """The event trigger's vectorised form decides every frame as the scalar one does: with
    and without a heartbeat, thresholds that decay or not, offsets, and periodic runs in the
    same batch (two groups of triggers)."""
    base = ["clock.duration_s=120", "coordination.law=stamped"]
    ev = [*base, "coordination.trigger=event"]
    scns = [
        sc.from_raw(paper_raw, ev),
        sc.from_raw(paper_raw, [*ev, "coordination.trigger_params.max_silence_s=7",
                                "coordination.trigger_params.min_interval_s=0.35",
                                "vehicle.auv2.broadcast_offset_s=0.2"]),
        sc.from_raw(paper_raw, [*ev, "coordination.trigger_params.c1=0",
                                "coordination.trigger_params.eps0=0.5",
                                "channel.bernoulli.p=0.3", "seed=5"]),
        sc.from_raw(paper_raw, [*base, "coordination.broadcast_jitter_s=0.3"]),
    ]
    batched = run_batch(scns, kernel=kernel)
    sent = []
    for scn, tr in zip(scns, batched, strict=True):
        scalar = collect(scn)
        assert_same(scalar, tr, exact=kernel == "numba")
        assert tr.tx_t_ns == scalar.tx_t_ns
        sent.append(tr.frames_sent)
    assert sent[3] == 720 and all(n < 0.6 * 720 for n in sent[:3]), sent   # the event runs sent fewer


def test_a_plugin_with_a_vectorised_form_runs_batched_and_one_without_is_named(paper_raw, tmp_path,
                                                                              monkeypatch):
    from shoal import plugins

    monkeypatch.syspath_prepend(str(ROOT / "examples" / "plugins"))
    monkeypatch.setattr(plugins, "_cache", {})
    (tmp_path / "plain_law.py").write_text(
        "class Law:\n"
        "    def __init__(self, params, ctx):\n"
        "        self.v_L = ctx.v_L\n"
        "    def rate(self, t_ns, gamma, heard):\n"
        "        return self.v_L\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    sets = ["clock.duration_s=200", 'coordination.law="shoal_saturated:SaturatedConsensus"',
            "coordination.params.k_c=0.2"]
    scn = sc.from_raw(paper_raw, sets)
    assert unsupported(scn) is None
    [batched] = run_batch([scn, sc.from_raw(paper_raw, [*sets, "seed=7", "channel.bernoulli.p=0.2"])])[:1]
    assert_same(collect(scn), batched, exact=DEFAULT == "numba")
    plain = sc.from_raw(paper_raw, ['coordination.law="plain_law:Law"'])
    assert unsupported(plain) == ("coordination.law: plain_law:Law has no vectorised form (a batch "
                                  "classmethod, docs/EXTENDING.md): scalar-only")


# -- the water and the navigation (docs/OCEAN.md) ------------------------------------------
CURRENT = ['ocean.current.kind="constant"', "ocean.current.speed_mps=0.3", "ocean.current.direction_deg=90"]
DR = ['navigation.kind="dead_reckoning"', "navigation.dvl={sigma_mps=0.01, scale_sigma=0.01}",
      "navigation.ahrs={heading_sigma_deg=0.1, heading_bias_sigma_deg=0.5}", "navigation.depth.sigma_m=0.02",
      "navigation.initial_sigma_m=1.0"]


def test_constant_currents_and_dead_reckoning_run_batched_as_the_scalar_engine_runs_them(paper_raw):
    """One batch: a current, dead reckoning, both on one vehicle beside another's own current,
    and still water: each run's trace is its scalar run's, to the bit (the numpy kernel: the
    numba kernel has neither, and a batch with them runs on numpy)."""
    base = ["clock.duration_s=150"]
    scns = [sc.from_raw(paper_raw, [*base, *CURRENT]),
            sc.from_raw(paper_raw, [*base, *DR, "seed=4"]),
            sc.from_raw(paper_raw, [*base, *DR, *CURRENT, 'vehicle.auv3.current.kind="constant"',
                                    "vehicle.auv3.current.speed_mps=0.1",
                                    "vehicle.auv3.current.vertical_mps=0.01"]),
            sc.from_raw(paper_raw, base)]
    assert all(unsupported(s) is None for s in scns)
    for scalar, batched in zip([collect(s) for s in scns], run_batch(scns, kernel=DEFAULT), strict=True):
        assert_same(scalar, batched, exact=True)
    # and the water and the navigation did something: the runs differ from still water
    still = collect(scns[3])
    assert np.abs(collect(scns[0]).position_m - still.position_m).max() > 1.0


@pytest.mark.parametrize("override, key", [
    (['ocean.current.kind="gauss-markov"', "ocean.current.speed_mps=0.3"], "ocean.current.kind"),
    ([*CURRENT, "ocean.current.profile={depth_m=[0.0, 50.0], factor=[1.0, 0.5]}"], "ocean.current.profile"),
    ([*CURRENT, 'path_following.current_compensation="observer"'], "path_following.current_compensation"),
    ([*DR, "navigation.fixes={period_s=10.0}"], "navigation.fixes"),
    (['vehicle.auv2.current.kind="tidal"',
      'vehicle.auv2.current.constituents=[{name="M2", amplitude_mps=0.3}]'],
     "vehicle.auv2.current.kind"),
])
def test_what_the_batched_engine_does_not_run_of_the_water_is_named(paper_raw, override, key):
    why = unsupported(sc.from_raw(paper_raw, override))
    assert why is not None and why.startswith(key + ":") and "scalar-only" in why, why
