"""The Micromodem's side of the NMEA interface: rates, NVRAM parameters, the sentences it
sends, its error numbers. Pure: formatting and tables, no state.

Field layouts follow the WHOI Micro-Modem Software Interface Guide as the clients that
parse them read them (WHOI's pyacomms 3.1.1 ``messageparser`` and ``cyclestats``, Goby3's
``MMDriver``, WHOI's ``libumutil``). Times are the modem's clock (``umodem.node``): UTC,
hours to seconds for ``HHMMSS``, microseconds where a sentence has a fraction.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from umodem.nmea import format_sentence

FIRMWARE = "0.94.0.00"     # the interface emulated: Micromodem-1 firmware 0.94 ($CACST/$CAXST version 6)
ID = "AUV"                 # the $CAREV identity of the main firmware

# $CACST / $CAXST packet types, $CARXP packet kinds
FSK, FSK_MINI, PSK = 1, 2, 3


@dataclass(frozen=True, slots=True)
class Rate:
    number: int
    name: str
    frames: int           # frames in a packet
    frame_bytes: int      # bytes in a frame

    @property
    def packet_bytes(self) -> int:
        return self.frames * self.frame_bytes

    @property
    def packet_type(self) -> int:
        return FSK if self.number == 0 else PSK


# The Micromodem's packet rates (pyacomms' Rates, Goby's PACKET_FRAME_COUNT / PACKET_SIZE)
RATES = {r.number: r for r in (
    Rate(0, "FH-FSK 80 bps", 1, 32),
    Rate(1, "PSK BCH 128:8", 3, 64),
    Rate(2, "PSK DSS 1/15", 3, 64),
    Rate(3, "PSK DSS 1/7", 2, 256),
    Rate(4, "PSK BCH 64:10", 2, 256),
    Rate(5, "PSK Hamming 14:9", 8, 256),
    Rate(6, "PSK DSS 1/15, 32-byte frames", 6, 32),
)}

# shoal's modem presets that are a Micromodem rate (shoal.modems): the channel models that rate
PRESET_RATE = {"micromodem-fsk": 0, "micromodem-psk1": 1, "micromodem-psk3": 3, "micromodem-psk5": 5}


@dataclass(frozen=True, slots=True)
class Param:
    name: str
    default: int
    lo: int
    hi: int
    meaning: str
    read_only: bool = False


# The NVRAM parameters this modem keeps ($CCCFG / $CCCFQ). Those marked "(stored)" are
# accepted, kept and reported; nothing in the emulation depends on them.
PARAMS = {p.name: p for p in (
    Param("AGN", 250, 0, 255, "analog gain, reported in $CACST (stored)"),
    Param("ASD", 0, 0, 1, "1: transmit zeros when the host does not answer a $CADRQ in time"),
    Param("BW0", 4000, 1, 100000, "bandwidth [Hz] (stored; $CACST/$CAXST report the channel's)"),
    Param("CST", 1, 0, 1, "1: a $CACST after each reception"),
    Param("CTO", 10, 0, 3600, "cycle timeout [s] (stored)"),
    Param("DTO", 5, 1, 3600, "data timeout: seconds of the modem's clock to wait for $CCTXD after $CADRQ"),
    Param("FC0", 25000, 1, 1000000, "carrier [Hz] (stored; $CACST/$CAXST report the channel's)"),
    Param("PCM", 0, 0, 1, "passband recording (stored)"),
    Param("REV", 1, 0, 1, "1: a $CAREV every 10 s of wall time (and always on connect)"),
    Param("RXP", 1, 0, 1, "1: a $CARXP when a packet's first bit reaches the modem"),
    Param("SRC", 0, 0, 127, "this modem's address"),
    Param("TAT", 50, 0, 10000, "turn-around time [ms] (stored)"),
    Param("TXF", 1, 0, 1, "1: a $CATXF when a transmission ends"),
    Param("TXP", 1, 0, 1, "1: a $CATXP when a transmission starts"),
    Param("XST", 1, 0, 1, "1: a $CAXST after each transmission"),
    Param("pwramp.txlevel", 3, 0, 3, "transmit power level (stored; ros_acomms sets it)"),
    Param("xmit.txinhibit", 1, 0, 2, "2: transmissions inhibited ($CAXST mode 3, nothing sent)"),
)}
INFO = {"info.firmware_version": FIRMWARE}     # read-only, $CCCFQ,info or by name


# -- error numbers ($CAERR,HHMMSS,<module>,<number>,<text>) --------------------------------
# module NMEA: the sentence could not be used (Goby's driver stops waiting for a reply then)
E_NMEA_CHECKSUM, E_NMEA_UNKNOWN, E_NMEA_FIELDS, E_NMEA_TOO_LONG, E_NMEA_CLIENTS = 1, 2, 3, 4, 5
# module CYC ($CCCYC)
E_CYC_RATE, E_CYC_UPLINK, E_CYC_BUSY, E_CYC_FRAMES = 1, 2, 3, 4
# module TXD ($CCTXD)
E_TXD_FRAME, E_TXD_PACKET, E_TXD_FULL = 1, 2, 3
# module CFG ($CCCFG, $CCCFQ)
E_CFG_UNKNOWN, E_CFG_VALUE = 1, 2
# module PSHLN (shoal's position sentence)
E_POS_MODE = 1


# -- the modem's clock -----------------------------------------------------------------
EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
CLOCK_END = datetime(3000, 1, 1, tzinfo=UTC)    # the host may set the clock up to here (far from 9999)


def clock_time(t_ns: int) -> datetime:
    """A modem clock reading (ns since the Unix epoch) as UTC, to the microsecond."""
    return EPOCH + timedelta(microseconds=t_ns // 1000)


def hhmmss(t_ns: int) -> str:
    return clock_time(t_ns).strftime("%H%M%S")


def toa_text(t_ns: int) -> str:
    """``YYYYMMDDHHMMSS.ffffff`` ($CACST version 6 time of arrival)."""
    return clock_time(t_ns).strftime("%Y%m%d%H%M%S.%f")


def iso_text(t_ns: int) -> str:
    """``YYYY-MM-DDTHH:MM:SS.ffffffZ`` ($CATMS, $CATMQ)."""
    return clock_time(t_ns).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


# -- what the modem sends ----------------------------------------------------------------
def carev(t_ns: int) -> bytes:
    return format_sentence("CAREV", hhmmss(t_ns), ID, FIRMWARE)


def cacfg(name: str, value) -> bytes:
    return format_sentence("CACFG", name, value)


def caerr(t_ns: int, module: str, number: int, text: str) -> bytes:
    return format_sentence("CAERR", hhmmss(t_ns), module, number, _plain(text))


def data_timeout(t_ns: int, frame: int) -> bytes:
    """``$CAERR,HHMMSS,DATA_TIMEOUT,<frame>,...``: the host did not answer a $CADRQ in time
    (pyacomms reads the frame number from the third field)."""
    return format_sentence("CAERR", hhmmss(t_ns), "DATA_TIMEOUT", frame, "no data from the host")


def cacyc(cmd: int, src: int, dest: int, rate: int, ack: int, frames: int) -> bytes:
    return format_sentence("CACYC", cmd, src, dest, rate, ack, frames)


def cadrq(t_ns: int, src: int, dest: int, ack: int, nbytes: int, frame: int) -> bytes:
    return format_sentence("CADRQ", hhmmss(t_ns), src, dest, ack, nbytes, frame)


def catxd(src: int, dest: int, ack: int, nbytes: int) -> bytes:
    return format_sentence("CATXD", src, dest, ack, nbytes)


def catxp(nbytes: int) -> bytes:
    return format_sentence("CATXP", nbytes)


def catxf(nbytes: int) -> bytes:
    return format_sentence("CATXF", nbytes)


def carxp(packet_type: int) -> bytes:
    """``$CARXP,<0 FSK | 1 PSK>``: a packet's first bit reached the modem."""
    return format_sentence("CARXP", 0 if packet_type in (FSK, FSK_MINI) else 1)


def carxd(src: int, dest: int, ack: int, frame: int, hexdata: str) -> bytes:
    return format_sentence("CARXD", src, dest, ack, frame, hexdata)


def camsg(kind: str, number: int) -> bytes:
    return format_sentence("CAMSG", kind, number)


def caclk(t_ns: int) -> bytes:
    c = clock_time(t_ns)
    return format_sentence("CACLK", c.year, c.month, c.day, c.hour, c.minute, c.second)


def catms(t_ns: int) -> bytes:
    """``$CATMS,<timed out 0>,<time>``: the clock was set (pyacomms, Goby read field 2)."""
    return format_sentence("CATMS", 0, iso_text(t_ns))


def catmq(t_ns: int, set_by_host: bool) -> bytes:
    """``$CATMQ,<time>,<clock source>,<pps source>``: RTC from the host's command (2) or the
    onboard RTC (1); PPS from the fleet's common clock, reported as external (3)."""
    return format_sentence("CATMQ", iso_text(t_ns), 2 if set_by_host else 1, 3)


def camsc(src: int, dest: int, arg: int) -> bytes:
    return format_sentence("CAMSC", src, dest, arg)


def caalq(api_level: int = 11) -> bytes:
    return format_sentence("CAALQ", 0, api_level)


@dataclass(frozen=True, slots=True)
class TransmitStats:
    """``$CAXST`` (version 6), one transmission."""

    t_ns: int                 # modem clock at the start of the transmission
    toa_mode: int
    mode: int                 # 0 sent; 3 inhibited; 4 data timeout
    bandwidth_hz: int
    carrier_hz: int
    rate: int
    src: int
    dest: int
    ack: int
    frames_expected: int
    frames_sent: int
    packet_type: int
    nbytes: int


def caxst(x: TransmitStats) -> bytes:
    c = clock_time(x.t_ns)
    return format_sentence("CAXST", 6, c.strftime("%Y%m%d"), c.strftime("%H%M%S.%f"), x.toa_mode, x.mode,
                           0, x.bandwidth_hz, x.carrier_hz, x.rate, x.src, x.dest, x.ack,
                           x.frames_expected, x.frames_sent, x.packet_type, x.nbytes)


NOT_MODELLED_DB = -100     # the Micromodem's own "no value" for an SNR


@dataclass(frozen=True, slots=True)
class CycleStats:
    """``$CACST`` (version 6), one reception. Fields the channel does not model are zero,
    SNRs it does not model -100 (the modem's own "no value"); see docs/MODEM.md."""

    mode: int                 # 0 good, 1 bad CRC
    toa_ns: int               # modem clock when the packet's first bit reached the modem
    toa_mode: int
    agn: int
    rate: int
    src: int
    dest: int
    psk_error: int            # 0 none, 2 bad CRC on the header
    packet_type: int
    frames: int
    bad_frames: int
    snr_db: float | None
    carrier_hz: int
    bandwidth_hz: int


def cacst(c: CycleStats) -> bytes:
    snr = NOT_MODELLED_DB if c.snr_db is None else round(c.snr_db, 1)
    dqf = (255 if c.mode == 0 else 0) if c.packet_type in (FSK, FSK_MINI) else 0
    return format_sentence(
        "CACST", 6, c.mode, toa_text(c.toa_ns), c.toa_mode,
        0, 0, 0, 0,                    # matched filter: peak, power, ratio, SPL
        c.agn, 0, 0, 0, 0,             # AGN, shifts: ainp, ain, mfd, p2b
        c.rate, c.src, c.dest, c.psk_error, c.packet_type, c.frames, c.bad_frames,
        0, f"{snr:.1f}", f"{snr:.1f}", f"{NOT_MODELLED_DB:.1f}",   # RSS, SNR in, out, symbol
        "0.0", dqf, "0.0", 0,          # MSE, DQF, Doppler, noise
        c.carrier_hz, c.bandwidth_hz, 0)   # carrier, bandwidth, PCM


def _plain(text: str) -> str:
    """Free text for a field: no commas, no reserved characters, printable ASCII."""
    out = "".join(ch if ch.isascii() and ch.isprintable() and ch not in ",!\\^~$*" else " " for ch in text)
    return out[:80]
