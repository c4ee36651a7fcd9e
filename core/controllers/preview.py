"""`preview`: the LQR with optimal preview over the path's curvature changes `horizon_s` ahead in
place of the feed-forward ([controller.preview], the LQR's weights and the horizon)."""

from __future__ import annotations

import numpy as np

from .base import ControlInput, ControlOutput, LawSetup
from .lqr import Lqr


class PreviewLqr(Lqr):
    """`preview`: the LQR with the path's curvature changes over `horizon_s` ahead as a known
    disturbance (optimal preview control): u = -K x - sum_j Kw_j w_{k+j}, with w_k the change of
    the path curvature over period k, Kw_j = (R + B'PB)^-1 B' (A - BK)'^j P E. The preview sum
    is the feed-forward: it starts turning early by as much as the lag and the offset need."""

    name = "preview"
    table = "preview"

    def __init__(self, setup: LawSetup) -> None:
        super().__init__(setup)
        period_s, speed_mps = setup.period_s, setup.speed_mps
        A, B, P = self._A, self._B, self._P
        K = np.array([self.K])
        S = float(self.weights.r_kappa + (B.T @ P @ B)[0, 0])
        E = np.array([[0.0], [0.0], [0.0], [-1.0]])  # a step of the path curvature lowers delta
        ac_t = (A - B @ K).T
        n = max(1, int(round(self.weights.horizon_s / period_s)))
        kw, m = [], P @ E
        for _ in range(n):
            kw.append(float((B.T @ m)[0, 0]) / S)
            m = ac_t @ m
        self.Kw = kw
        self.step_m = speed_mps * period_s

    def gains(self) -> dict:
        g = super().gains()
        g["weights"]["horizon_s"] = self.weights.horizon_s
        g["Kw"] = self.Kw
        return g

    def step(self, x: ControlInput) -> ControlOutput:
        self._advance(x)
        if not self.feedforward:
            u = self._feedback(x, 0.0)
            return self._finish(x, u, 0.0, {"lqr_integral_m_s": self._integral,
                                            "lqr_kappa_act_1pm": self._kappa_act})
        kappa_now = x.kappa_1pm
        preview = 0.0
        k_prev = kappa_now
        s, h = x.station_m, self.step_m
        curv = x.curvature_at
        for j, kw in enumerate(self.Kw, start=1):
            k_next = curv(s + h * j)
            preview -= kw * (k_next - k_prev)
            k_prev = k_next
        u = self._feedback(x, kappa_now)
        kappa_ff = kappa_now + preview
        return self._finish(x, kappa_ff + u, kappa_ff,
                            {"lqr_integral_m_s": self._integral, "lqr_kappa_act_1pm": self._kappa_act})
