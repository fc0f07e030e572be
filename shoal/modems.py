"""Modem presets (ACOUSTICS.md table), so scenarios say ``modem = "micromodem-fsk"``.

Figures are the manufacturers' published ones: bit rate, largest frame, carrier
band. Preamble and header are ours (typical: a ~0.5 s detection preamble, a few
bytes of modem header); source levels are typical of small AUV modems. Every field
can be overridden in ``[channel.modem_params]``.
"""

from __future__ import annotations

import math

INF = math.inf

PRESETS: dict[str, dict] = {
    # airtime 0: only latency and losses (the seed paper's abstraction)
    "ideal": dict(bitrate_bps=INF, max_frame_bytes=10**9, preamble_s=0.0, header_bytes=0,
                  center_khz=25.0, bandwidth_khz=5.0, source_level_db=185.0, modulation="bpsk"),
    # WHOI Micromodem FSK, rate 0: 80 bps, one 32-byte frame; 25 kHz band, 4 kHz wide
    "micromodem-fsk": dict(bitrate_bps=80.0, max_frame_bytes=32, preamble_s=0.5, header_bytes=2,
                           center_khz=25.0, bandwidth_khz=4.0, source_level_db=185.0, modulation="bfsk"),
    # WHOI Micromodem PSK rate 1 (3 x 64 B frames) and rate 5 (8 x 256 B)
    "micromodem-psk1": dict(bitrate_bps=520.0, max_frame_bytes=192, preamble_s=0.5, header_bytes=4,
                            center_khz=25.0, bandwidth_khz=5.0, source_level_db=185.0, modulation="bpsk"),
    "micromodem-psk5": dict(bitrate_bps=5000.0, max_frame_bytes=2048, preamble_s=0.5, header_bytes=4,
                            center_khz=25.0, bandwidth_khz=5.0, source_level_db=185.0, modulation="bpsk"),
    # Blueprint/Succorfish Nanomodem v3: 640 bps, 64 B, 24-32 kHz
    "nanomodem-v3": dict(bitrate_bps=640.0, max_frame_bytes=64, preamble_s=0.2, header_bytes=2,
                         center_khz=28.0, bandwidth_khz=8.0, source_level_db=168.0, modulation="bfsk"),
    # Popoto: 80 - 10240 bps; the robust and the fastest setting
    "popoto-80": dict(bitrate_bps=80.0, max_frame_bytes=256, preamble_s=0.4, header_bytes=4,
                      center_khz=30.0, bandwidth_khz=10.0, source_level_db=180.0, modulation="bfsk"),
    "popoto-10240": dict(bitrate_bps=10240.0, max_frame_bytes=1024, preamble_s=0.4, header_bytes=4,
                         center_khz=30.0, bandwidth_khz=10.0, source_level_db=180.0, modulation="bpsk"),
    # Sonardyne Modem 6: 100 - 9000 bps (TS0 - TS7)
    "sonardyne-m6-ts0": dict(bitrate_bps=100.0, max_frame_bytes=512, preamble_s=0.3, header_bytes=4,
                             center_khz=25.0, bandwidth_khz=6.0, source_level_db=190.0, modulation="bfsk"),
    "sonardyne-m6-ts7": dict(bitrate_bps=9000.0, max_frame_bytes=4096, preamble_s=0.3, header_bytes=4,
                             center_khz=25.0, bandwidth_khz=6.0, source_level_db=190.0, modulation="bpsk"),
}


def airtime_s(modem: dict, payload_bytes: int) -> float:
    """preamble + 8 (header + payload) / bit rate."""
    rate = modem["bitrate_bps"]
    bits = 8 * (modem["header_bytes"] + payload_bytes)
    return modem["preamble_s"] + (0.0 if math.isinf(rate) else bits / rate)


DEFAULT_TDMA_RANGE_M = 1500.0
COORD_FRAME_BYTES = 31          # shoal.frame.FRAME_BYTES
SLOWEST_WATER_MPS = 1450.0      # when the sound speed varies, size slots for the slowest


def tdma_slot_s(cfg, payload_bytes: int = COORD_FRAME_BYTES) -> float:
    """The TDMA slot of a ``ChannelCfg``: airtime + latency + max propagation + guard (or
    ``mac.slot_s`` when set). A reception must end before the next sender's slot
    begins, or half-duplex modems lose it."""
    if cfg.mac.slot_s is not None:
        return cfg.mac.slot_s
    from shoal.scenario import resolve_modem

    modem = resolve_modem(cfg.modem, cfg.modem_params)
    reach = cfg.mac.max_range_m or cfg.max_range_m or DEFAULT_TDMA_RANGE_M
    c = cfg.sound_speed.c_mps if cfg.sound_speed.model == "constant" else SLOWEST_WATER_MPS
    return airtime_s(modem, payload_bytes) + cfg.latency_s + reach / c + cfg.mac.guard_s
