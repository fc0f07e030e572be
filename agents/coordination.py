"""Coordination laws (CONTROL.md section 3; the seed paper's eq. 6 and Remark 6).

Each vehicle keeps the latest frame of each in-neighbour j: (gamma_j, t_j) with
t_j the *sender's* stamp, and when it arrived. Neighbour j is active if that
arrival lies within ``stale_after`` of now. With N active neighbours (k/N weights,
the paper's Theorem 4):

    eq6:      v_r = v_L - (k/N) sum_j (gamma_i - gamma_j)
    remark6:  v_r = (1 + k tau_hat) v_L - (k/N) sum_j (gamma_i - gamma_j)
    stamped:  v_r = v_L - (k/N) sum_j (gamma_i - [gamma_j + v_L (t - t_j)])
    N = 0:    v_r = v_L

``stamped`` extrapolates each neighbour from its own timestamp to now: it needs no
knowledge of the delay and copes with delays that vary frame to frame.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class _Latest:
    gamma: float
    t_stamp_ns: int
    t_rx_ns: int


class Coordinator:
    def __init__(
        self, law: str, k: float, v_L: float, assumed_delay_s: float,
        stale_after_s: float, neighbours: list[str],
    ) -> None:
        if law not in ("eq6", "remark6", "stamped"):
            raise ValueError(f"unknown coordination law {law!r}")
        self.law, self.k, self.v_L = law, k, v_L
        self.lead = (1.0 + k * assumed_delay_s) * v_L if law == "remark6" else v_L
        self.stale_after_ns = int(round(stale_after_s * 1e9))
        self.neighbours = set(neighbours)
        self.latest: dict[str, _Latest] = {}

    def set_neighbours(self, neighbours: list[str]) -> None:
        self.neighbours = set(neighbours)
        for j in list(self.latest):
            if j not in self.neighbours:
                del self.latest[j]

    def receive(self, src: str, gamma: float, t_stamp_ns: int, t_rx_ns: int) -> bool:
        """Keep the newest frame of a neighbour (by stamp). False if not accepted."""
        if src not in self.neighbours:
            return False
        old = self.latest.get(src)
        if old is not None and t_stamp_ns <= old.t_stamp_ns:
            return False   # out of order or duplicate: an older measurement never wins
        self.latest[src] = _Latest(gamma, t_stamp_ns, t_rx_ns)
        return True

    def rate(self, t_ns: int, gamma_i: float) -> tuple[float, int]:
        """(v_r, number of active neighbours) at time ``t_ns``."""
        acc, n = 0.0, 0
        horizon = t_ns - self.stale_after_ns
        stamped = self.law == "stamped"
        for nb in self.latest.values():
            if nb.t_rx_ns < horizon or nb.t_rx_ns > t_ns:
                continue
            gj = nb.gamma + self.v_L * (t_ns - nb.t_stamp_ns) * 1e-9 if stamped else nb.gamma
            acc += gamma_i - gj
            n += 1
        if n == 0:
            return self.v_L, 0
        return self.lead - self.k * acc / n, n
