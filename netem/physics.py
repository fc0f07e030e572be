"""Underwater acoustic propagation, noise and bit-error formulas (ACOUSTICS.md).

Units: frequency in kHz, range in metres, levels in dB re 1 uPa (at 1 m for source
levels), powers summed in linear units, never in dB. References:

- Thorp absorption (Thorp 1967; as in Stojanovic 2007, "On the relationship between
  capacity and distance in an underwater acoustic communication channel").
- Mackenzie (1981), "Nine-term equation for sound speed in the oceans", JASA 70(3).
- Wenz-style noise PSD, turbulence / shipping / wind / thermal (Coates 1989, via
  Stojanovic 2007).
- BER of coherent BPSK, non-coherent BFSK, and BPSK in Rayleigh fading (Proakis).
"""

from __future__ import annotations

import math


def thorp_db_per_km(f_khz: float) -> float:
    """Absorption coefficient alpha(f) in dB/km (Thorp; f >= 0.4 kHz)."""
    f2 = f_khz * f_khz
    return 0.11 * f2 / (1 + f2) + 44 * f2 / (4100 + f2) + 2.75e-4 * f2 + 0.003


def mackenzie_mps(temperature_c: float, salinity_psu: float, depth_m: float) -> float:
    """Speed of sound in sea water (Mackenzie 1981), m/s; valid 0-30 C, 30-40 PSU, 0-8000 m."""
    T, S, D = temperature_c, salinity_psu, depth_m
    return (1448.96 + 4.591 * T - 5.304e-2 * T * T + 2.374e-4 * T ** 3 + 1.340 * (S - 35)
            + 1.630e-2 * D + 1.675e-7 * D * D - 1.025e-2 * T * (S - 35) - 7.139e-13 * T * D ** 3)


def teos10_mps(temperature_c: float, salinity_psu: float, depth_m: float, latitude_deg: float = 0.0) -> float:
    """Speed of sound from TEOS-10 (the ``gsw`` package, optional dependency)."""
    try:
        import gsw
    except ImportError:
        raise RuntimeError("sound_speed model 'teos10' needs the gsw package: pip install gsw") from None
    p = gsw.p_from_z(-depth_m, latitude_deg)
    sa = gsw.SA_from_SP(salinity_psu, p, 0.0, latitude_deg)
    ct = gsw.CT_from_t(sa, temperature_c, p)
    return float(gsw.sound_speed(sa, ct, p))


def transmission_loss_db(range_m: float, f_khz: float, spreading_k: float = 1.5) -> float:
    """TL = k 10 log10(r) + alpha(f) r / 1000 (r in metres, referred to 1 m)."""
    r = max(range_m, 1.0)
    return spreading_k * 10.0 * math.log10(r) + thorp_db_per_km(f_khz) * r / 1000.0


def noise_psd_db(f_khz: float, shipping: float = 0.5, wind_mps: float = 0.0) -> float:
    """Ambient noise power spectral density, dB re uPa^2/Hz: the four sources summed
    as powers (shipping activity 0..1, wind speed in m/s)."""
    lf = math.log10(f_khz)
    turbulence = 17 - 30 * lf
    ship = 40 + 20 * (shipping - 0.5) + 26 * lf - 60 * math.log10(f_khz + 0.03)
    wind = 50 + 7.5 * math.sqrt(wind_mps) + 20 * lf - 40 * math.log10(f_khz + 0.4)
    thermal = -15 + 20 * lf
    return 10 * math.log10(sum(10 ** (x / 10) for x in (turbulence, ship, wind, thermal)))


def noise_level_db(f_khz: float, bandwidth_hz: float, shipping: float = 0.5, wind_mps: float = 0.0) -> float:
    return noise_psd_db(f_khz, shipping, wind_mps) + 10 * math.log10(bandwidth_hz)


def ebn0_db(snr_db: float, bandwidth_hz: float, bitrate_bps: float) -> float:
    return snr_db + 10 * math.log10(bandwidth_hz / bitrate_bps)


def ber(ebn0_db_value: float, modulation: str) -> float:
    """Bit error rate at Eb/N0 for ``bpsk`` (coherent), ``bfsk`` (non-coherent),
    ``bpsk-rayleigh`` (coherent BPSK in Rayleigh fading)."""
    g = 10 ** (ebn0_db_value / 10)
    if modulation == "bpsk":
        return 0.5 * math.erfc(math.sqrt(g))
    if modulation == "bfsk":
        return 0.5 * math.exp(-g / 2)
    if modulation == "bpsk-rayleigh":
        return 0.5 * (1 - math.sqrt(g / (1 + g)))
    raise ValueError(f"unknown modulation {modulation!r}")


def per(bit_error_rate: float, n_bytes: int) -> float:
    """Packet error rate of ``n_bytes`` with independent bit errors."""
    if bit_error_rate <= 0.0:
        return 0.0
    return -math.expm1(8 * n_bytes * math.log1p(-min(bit_error_rate, 0.5)))


def ge_stay_good(p_gb: float, p_bg: float, dt_s: float) -> float:
    """P(good at t + dt | good at t) of a two-state continuous-time Markov chain with
    rates p (good -> bad) and r (bad -> good), 1/s: [r + p e^{-(p+r) dt}] / (p + r)."""
    s = p_gb + p_bg
    return 1.0 if s == 0 else (p_bg + p_gb * math.exp(-s * dt_s)) / s


def ge_stay_bad(p_gb: float, p_bg: float, dt_s: float) -> float:
    s = p_gb + p_bg
    return 1.0 if s == 0 else (p_gb + p_bg * math.exp(-s * dt_s)) / s
