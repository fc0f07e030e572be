"""Nodes on the MemoryBus: malformed input is counted, never raised, never kept silently."""

from __future__ import annotations

import random

import msgspec

from agents.vehicle import Vehicle, VehicleNode
from netem.channel import AcousticChannel
from netem.node import NetemNode
from shoal import messages as m
from shoal import scenario as sc
from shoal.bus import MemoryBus
from shoal.frame import CoordFrame, encode_frame
from shoal.keys import Keys
from viz.mcap_io import McapRunWriter, read_recording
from viz.recorder import RecorderNode

K = Keys("paper")


def setup(raw, tmp_path=None):
    scn = sc.from_raw(raw, ["channel.outage.down_fraction=0.0", "channel.latency_s=0.0"])
    bus = MemoryBus()
    hears = {v.id: v.hears for v in scn.vehicle}
    ch = AcousticChannel(scn.channel, hears, scn.seed)
    netem = NetemNode(ch, bus, K, hears)
    nodes = [VehicleNode(Vehicle(v, scn), bus, K) for v in scn.vehicle]
    writer = rec = None
    if tmp_path is not None:
        writer = McapRunWriter(tmp_path / "r.mcap", scenario_toml="", scenario_resolved=sc.to_builtins(scn),
                               metadata={})
        rec = RecorderNode(writer, bus, K)
    return scn, bus, netem, nodes, writer, rec


def garbage(rnd: random.Random) -> list[bytes]:
    good = encode_frame(CoordFrame("auv1", 1, 1, 1.0))
    tx = m.AcommsTx(t_ns=0, vehicle_id="auv1", frame=good)
    return [
        rnd.randbytes(rnd.randint(0, 64)),
        good[: rnd.randint(0, 30)],
        msgspec.msgpack.encode({"type": "acomms_tx/1", "t_ns": "x"}),
        msgspec.msgpack.encode({"type": "nav/1", "gamma": float("nan")}),
        m.encode(msgspec.structs.replace(tx, frame=good[:-2])),          # truncated frame inside
        m.encode(msgspec.structs.replace(tx, frame=good + b"\0" * 100)),  # oversized frame
        b"\x00" * 5000,
    ]


def test_netem_counts_garbage_and_keeps_working(raw):
    scn, bus, netem, nodes, _, _ = setup(raw)
    rnd = random.Random(4)
    sent = 0
    for k in range(200):
        for payload in garbage(rnd):
            bus.publish(K.tx("auv1"), payload)
            bus.publish(K.nav("auv2"), payload)
            sent += 1
        netem.tick(k)
    assert sum(netem.rejected.values()) >= sent   # every tx garbage payload rejected
    # still relays good frames afterwards
    delivered = []
    bus.subscribe(K.rx("auv2"), lambda key, p: delivered.append(m.decode(p, m.AcommsRx)))
    nodes[0].tick(0)
    netem.tick(0)
    assert [d.src for d in delivered] == ["auv1"]


def test_netem_rejects_a_frame_whose_key_names_another_vehicle(raw):
    scn, bus, netem, nodes, _, _ = setup(raw)
    frame = encode_frame(CoordFrame("auv3", 0, 0, 1.0))
    bus.publish(K.tx("auv1"), m.encode(m.AcommsTx(t_ns=0, vehicle_id="auv3", frame=frame)))
    bus.publish(K.tx("auv1"), m.encode(m.AcommsTx(t_ns=0, vehicle_id="auv1", frame=frame)))
    netem.tick(0)
    assert netem.rejected == {"tx_key_mismatch": 1, "frame_src_mismatch": 1}
    assert netem.channel.stats.frames == 0


def test_vehicle_rejects_bad_rx_and_uses_good(raw):
    scn, bus, netem, nodes, _, _ = setup(raw)
    auv2 = nodes[1]
    good = encode_frame(CoordFrame("auv1", 0, 0, 80.0))
    rx = m.AcommsRx(t_ns=0, vehicle_id="auv2", src="auv1", seq=0, t_tx_ns=0, travel_s=0.0,
                    range_m=None, frame=good)
    for payload in garbage(random.Random(1)):
        bus.publish(K.rx("auv2"), payload)
    bus.publish(K.rx("auv2"), m.encode(msgspec.structs.replace(rx, frame=good[:-1])))
    bus.publish(K.rx("auv2"), m.encode(msgspec.structs.replace(rx, src="auv3")))   # src lies
    bus.publish(K.rx("auv2"), m.encode(rx))
    auv2.tick(0)
    assert auv2.rejected["rx_decode"] == 7
    assert auv2.vehicle.counters.rejected == {"truncated": 1, "src_mismatch": 1}
    assert auv2.vehicle.counters.frames_used == 1
    assert auv2.vehicle.coord.latest["auv1"].gamma == 80.0


def test_recorder_keeps_rejected_payloads_raw(raw, tmp_path):
    scn, bus, netem, nodes, writer, rec = setup(raw, tmp_path)
    for node in nodes:
        node.tick(0)
    bus.publish(K.nav("auv1"), b"\x01garbage")
    bus.publish("shoal/paper/auv1/unknown", b"zz")
    rec.tick(0)
    writer.close()
    assert rec.rejected == {"nav": 1, "other": 1}
    r = read_recording(tmp_path / "r.mcap")
    assert r.rejected == {"_rejected/shoal/paper/auv1/nav": 1, "_rejected/shoal/paper/auv1/unknown": 1}
    assert sum(1 for _ in r.of_type(m.Nav)) == 3
