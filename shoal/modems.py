"""Acoustic modems: the typed ``ModemCfg``, the presets (ACOUSTICS.md table), airtime.

A scenario names a preset (``modem = "micromodem-fsk"``) or gives a table
(``modem = { preset = "micromodem-fsk", bitrate_bps = 100.0 }``: the preset's values with
those replaced); ``[channel.modem_params]`` overrides single values of either. After
loading, ``ChannelCfg.modem`` is always a complete ``ModemCfg``.

Figures are the manufacturers' published ones: bit rate, largest frame, carrier band.
Preamble and header are ours (typical: a ~0.5 s detection preamble, a few bytes of
modem header); source levels are typical of small AUV modems. Multipath tolerances are
ours too, orders of magnitude: ~20 ms for the low-rate FSK settings (frequency hopping
lets echoes die out), 10 ms for the mid-rate PSK (an equaliser of that span), 5 ms for the
fastest settings.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

from shoal.clock import s_to_ns
from shoal.config import Cfg, ScenarioError, between, check_finite, translate

Modulation = Literal["bpsk", "bfsk", "bpsk-rayleigh"]
Watts = between(0.0, 1e5)
CurvePoint = tuple[between(-300.0, 300.0), between(0.0, 1.0)]     # (SNR dB, frame error rate)


class ModemCfg(Cfg):
    """One modem's figures. ``bitrate_bps`` None means an ideal modem: no time on air beyond
    the preamble (the seed paper's abstraction)."""

    preset: str = "ideal"                      # the preset these values started from
    # bounded so that every airtime is a finite number of int64 nanoseconds (at 1 bit/s, a
    # frame of the 31-byte coordination payload lasts 4 min; a 1 MB one 93 days)
    bitrate_bps: between(1.0, 1e9) | None = None
    max_frame_bytes: Annotated[int, msgspec.Meta(ge=1, le=10**9)] = 10**9
    preamble_s: between(0.0, 1e3) = 0.0
    header_bytes: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 0
    center_khz: between(1e-3, 1e4) = 25.0
    bandwidth_khz: between(1e-3, 1e4) = 5.0
    source_level_db: between(0.0, 300.0) = 185.0    # dB re 1 uPa at 1 m
    modulation: Modulation = "bpsk"
    # The longest multipath spread the receiver copes with (an equaliser's span, FSK's
    # dwell): with channel.propagation = "bellhop", arrivals later than this after the
    # first one are interference, not signal (netem.bellhop). None: any spread.
    multipath_tolerance_ms: between(0.0, 1e4) | None = None
    # Measured frame error rate vs in-band SNR: (SNR dB, FER) points, SNR increasing, used
    # instead of the BER -> PER formula with ``channel.snr.per = "curve"``: linear in FER
    # between points, clamped at the ends (as numpy.interp: the published tables' own use).
    # The curve is per modem sub-frame of ``per_curve_bytes``: a packet of n bytes (header
    # + payload) spans ceil(n / per_curve_bytes) sub-frames and is lost if any is.
    per_curve: list[CurvePoint] | None = None
    per_curve_bytes: Annotated[int, msgspec.Meta(ge=1, le=10**9)] | None = None
    # Power drawn by the modem, W: transmitting, receiving, listening (idle), asleep.
    # 0 means not modelled; ``sleep_w`` is carried for duty-cycling studies (the energy
    # figure assumes a modem that listens whenever it does not transmit or receive).
    tx_w: Watts = 0.0
    rx_w: Watts = 0.0
    idle_w: Watts = 0.0
    sleep_w: Watts = 0.0

    def frame_error_rate(self, snr_db: float) -> float:
        """The ``per_curve`` at ``snr_db``: linear interpolation in FER vs dB, clamped."""
        pts = self.per_curve
        if snr_db <= pts[0][0]:
            return pts[0][1]
        for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
            if snr_db < x1:
                return y0 + (y1 - y0) * (snr_db - x0) / (x1 - x0)
            if snr_db == x1:
                return y1
        return pts[-1][1]

    def curve_per(self, snr_db: float, n_bytes: int) -> float:
        """Packet error rate of ``n_bytes`` (header + payload) from the curve."""
        fer = self.frame_error_rate(snr_db)
        k = 1 if self.per_curve_bytes is None else max(1, -(-n_bytes // self.per_curve_bytes))
        return fer if k == 1 else 1.0 - (1.0 - fer) ** k

    def energy_j(self, tx_s: float, rx_s: float, elapsed_s: float) -> float:
        """Joules over ``elapsed_s``: tx_w x time on air + rx_w x time receiving + idle_w
        x the rest (never negative: overlapping receptions can add up to more than the time)."""
        return self.tx_w * tx_s + self.rx_w * rx_s + self.idle_w * max(0.0, elapsed_s - tx_s - rx_s)

    def airtime_s(self, payload_bytes: int) -> float:
        """preamble + 8 (header + payload) / bit rate: the one airtime formula."""
        if self.bitrate_bps is None:
            return self.preamble_s
        return self.preamble_s + 8 * (self.header_bytes + payload_bytes) / self.bitrate_bps

    def airtime_ns(self, payload_bytes: int) -> int:
        return s_to_ns(self.airtime_s(payload_bytes))

    @property
    def min_airtime_s(self) -> float:
        """The shortest time any frame spends on air (an empty payload)."""
        return self.airtime_s(0)


def _preset(name: str, **values) -> ModemCfg:
    return ModemCfg(preset=name, **values)


# The WHOI Micromodem's frame error rate vs SNR per PSK rate: the packet-performance
# tables of WHOI's ros_acomms simulator (ros_acomms_modeling, sim_packet_performance_node),
# which interpolates them with numpy.interp. One point per row: (SNR dB, FER). The curve
# is per modem frame (rate 1: 64 B, rates 3 and 5: 256 B).
MICROMODEM_PER = {
    1: [(-7.95718822832424, 1.0), (-7.60350310430977, 0.936666666666667),
        (-7.23414218974915, 0.726666666666667),
        (-6.84530249111293, 0.17), (-6.44364806498048, 0.02), (-6.01242663335914, 0.0)],
    3: [(-2.9215, 1.0), (-2.2806, 0.91), (-1.5853, 0.57), (-0.8275, 0.115), (0.0044, 0.025)],
    5: [(3.09699410930214, 1.0), (4.44256115246717, 0.135), (6.01504558096942, 0.0)],
}
# Micromodem power (WHOI Micromodem-2 figures as the issue gives them: 50 W transmitting,
# 158 mW receiving or listening, 5.8 mW asleep)
MICROMODEM_POWER = dict(tx_w=50.0, rx_w=0.158, idle_w=0.158, sleep_w=0.0058)


PRESETS: dict[str, ModemCfg] = {m.preset: m for m in (
    # airtime 0: only latency and losses (the seed paper's abstraction)
    _preset("ideal"),
    # WHOI Micromodem FSK, rate 0: 80 bps, one 32-byte frame; 25 kHz band, 4 kHz wide
    _preset("micromodem-fsk", bitrate_bps=80.0, max_frame_bytes=32, preamble_s=0.5, header_bytes=2,
            center_khz=25.0, bandwidth_khz=4.0, source_level_db=185.0, modulation="bfsk",
            multipath_tolerance_ms=20.0, **MICROMODEM_POWER),
    # WHOI Micromodem PSK rate 1 (3 x 64 B frames), rate 3 (2 x 256 B) and rate 5 (8 x 256 B),
    # with their measured error curves (``channel.snr.per = "curve"``)
    _preset("micromodem-psk1", bitrate_bps=520.0, max_frame_bytes=192, preamble_s=0.5, header_bytes=4,
            center_khz=25.0, bandwidth_khz=5.0, source_level_db=185.0, modulation="bpsk",
            multipath_tolerance_ms=10.0, per_curve=MICROMODEM_PER[1], per_curve_bytes=64, **MICROMODEM_POWER),
    _preset("micromodem-psk3", bitrate_bps=1200.0, max_frame_bytes=512, preamble_s=0.5, header_bytes=4,
            center_khz=25.0, bandwidth_khz=5.0, source_level_db=185.0, modulation="bpsk",
            multipath_tolerance_ms=5.0, per_curve=MICROMODEM_PER[3], per_curve_bytes=256, **MICROMODEM_POWER),
    _preset("micromodem-psk5", bitrate_bps=5000.0, max_frame_bytes=2048, preamble_s=0.5, header_bytes=4,
            center_khz=25.0, bandwidth_khz=5.0, source_level_db=185.0, modulation="bpsk",
            multipath_tolerance_ms=5.0, per_curve=MICROMODEM_PER[5], per_curve_bytes=256, **MICROMODEM_POWER),
    # Blueprint/Succorfish Nanomodem v3: 640 bps, 64 B, 24-32 kHz
    _preset("nanomodem-v3", bitrate_bps=640.0, max_frame_bytes=64, preamble_s=0.2, header_bytes=2,
            center_khz=28.0, bandwidth_khz=8.0, source_level_db=168.0, modulation="bfsk",
            multipath_tolerance_ms=10.0),
    # Popoto: 80 - 10240 bps; the robust and the fastest setting
    _preset("popoto-80", bitrate_bps=80.0, max_frame_bytes=256, preamble_s=0.4, header_bytes=4,
            center_khz=30.0, bandwidth_khz=10.0, source_level_db=180.0, modulation="bfsk",
            multipath_tolerance_ms=20.0),
    _preset("popoto-10240", bitrate_bps=10240.0, max_frame_bytes=1024, preamble_s=0.4, header_bytes=4,
            center_khz=30.0, bandwidth_khz=10.0, source_level_db=180.0, modulation="bpsk",
            multipath_tolerance_ms=5.0),
    # Sonardyne Modem 6: 100 - 9000 bps (TS0 - TS7)
    _preset("sonardyne-m6-ts0", bitrate_bps=100.0, max_frame_bytes=512, preamble_s=0.3, header_bytes=4,
            center_khz=25.0, bandwidth_khz=6.0, source_level_db=190.0, modulation="bfsk",
            multipath_tolerance_ms=20.0),
    _preset("sonardyne-m6-ts7", bitrate_bps=9000.0, max_frame_bytes=4096, preamble_s=0.3, header_bytes=4,
            center_khz=25.0, bandwidth_khz=6.0, source_level_db=190.0, modulation="bpsk",
            multipath_tolerance_ms=5.0),
)}


def resolve(spec: Any, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """A raw ``channel.modem`` (a preset name, or a table with an optional ``preset``) and
    ``channel.modem_params`` as the complete, validated table of a ``ModemCfg``.

    Raises ``ScenarioError`` naming the key the user wrote."""
    overrides = overrides or {}
    if not isinstance(overrides, dict):
        raise ScenarioError("channel.modem_params", "expected a table")
    if isinstance(spec, str):
        table: dict[str, Any] = {"preset": spec}
    elif isinstance(spec, dict):
        table = dict(spec)
    else:
        raise ScenarioError("channel.modem", "expected a preset name or a table")
    name = table.get("preset", "ideal")
    if name not in PRESETS:
        raise ScenarioError("channel.modem" if isinstance(spec, str) else "channel.modem.preset",
                            f"unknown modem {name!r}; known: {', '.join(PRESETS)}")
    if "preset" in overrides:
        raise ScenarioError("channel.modem_params.preset", "choose the preset with channel.modem")
    merged = {**msgspec.to_builtins(PRESETS[name]), **table, **overrides}
    fields = set(ModemCfg.__struct_fields__)

    def where(path: str) -> str:       # the key the user wrote: a parameter, or the modem table
        section = "modem_params" if path.split(".")[0].split("[")[0] in overrides else "modem"
        return f"channel.{section}.{path}"

    for key in overrides:
        if key not in fields:
            raise ScenarioError(f"channel.modem_params.{key}",
                                f"unknown modem parameter; known: {', '.join(sorted(fields - {'preset'}))}")
    try:
        modem = msgspec.convert(merged, ModemCfg)
    except msgspec.ValidationError as exc:
        raise translate(exc, rename=where) from None
    check_finite(modem, "channel.modem")
    _check_curve(modem, where)
    return msgspec.to_builtins(modem)


def _check_curve(modem: ModemCfg, where) -> None:
    pts = modem.per_curve
    if pts is None:
        return
    if not pts:
        raise ScenarioError(where("per_curve"), "needs at least one (snr_db, per) point")
    for i in range(1, len(pts)):
        if pts[i][0] <= pts[i - 1][0]:
            raise ScenarioError(where("per_curve"), f"point {i}: SNR must increase from point to point")


DEFAULT_TDMA_RANGE_M = 1500.0
COORD_FRAME_BYTES = 31          # shoal.frame.FRAME_BYTES
SLOWEST_WATER_MPS = 1450.0      # when the sound speed varies, size slots for the slowest


def aloha_slot_s(cfg, payload_bytes: int = COORD_FRAME_BYTES) -> float:
    """The slotted-ALOHA slot of a ``ChannelCfg``: a coordination frame's airtime + guard
    (or ``mac.slot_s`` when set)."""
    if cfg.mac.slot_s is not None:
        return cfg.mac.slot_s
    return cfg.modem.airtime_s(payload_bytes) + cfg.mac.guard_s


def tdma_slot_s(cfg, payload_bytes: int = COORD_FRAME_BYTES) -> float:
    """The TDMA slot of a ``ChannelCfg``: airtime + latency + max propagation + guard (or
    ``mac.slot_s`` when set). A reception must end before the next sender's slot
    begins, or half-duplex modems lose it."""
    if cfg.mac.slot_s is not None:
        return cfg.mac.slot_s
    reach = cfg.mac.max_range_m or cfg.max_range_m or DEFAULT_TDMA_RANGE_M
    c = cfg.sound_speed.c_mps if cfg.sound_speed.model == "constant" else SLOWEST_WATER_MPS
    return cfg.modem.airtime_s(payload_bytes) + cfg.latency_s + reach / c + cfg.mac.guard_s
