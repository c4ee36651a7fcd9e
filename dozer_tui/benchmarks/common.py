"""What the bench sections share: the seeds, the progress line, millisecond percentiles, RMS
cells, and the machine-speed probe the realtime figures are read against.
"""

from __future__ import annotations

import math
import random
import sys
import time

from core.numeric import percentile_ms

SEEDS = (11, 12)


def _progress(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


def _ms(values_s, q) -> float:
    return round(percentile_ms(values_s, q), 4)


def _cells(table: dict | None) -> dict | None:
    if not table:
        return None
    return {k: (round(v, 3) if isinstance(v, (int, float)) and v is not None else v)
            for k, v in table["all"].items()}


def _machine_probe_us(steps: int = 20000) -> float:
    """How fast this machine is right now: us per step of a fixed pure-Python workload, to read
    the realtime factors against (shared hosts vary 2x). The workload is written out here, apart
    from the project's code, so that speeding up the simulator does not move it: the plant's
    step as it was when the probe was introduced (a first-order lag per track, multiplicative
    noise from a fixed sequence, the slip, the arc chord, the pose history), driving straight.
    It reads about three quarters of the earlier probe's figure, which stepped the plant itself
    (with its noise draws and calls): compare factors only beside the same probe."""
    rnd = random.Random(1)
    noise = [rnd.gauss(0.0, 0.02) for _ in range(2 * steps)]
    dt, decay, a, inv_gauge, neg_icr = 0.005, math.exp(-0.005 / 0.15), math.exp(-0.005 / 0.5), 5.0, -0.01
    cl = cr = 0.1
    al = ar = nl = nr = x = y = th = t = 0.0
    history = []
    t0 = time.perf_counter()
    for j in range(0, 2 * steps, 2):
        al = cl + (al - cl) * decay
        ar = cr + (ar - cr) * decay
        nl = a * nl + noise[j]
        nr = a * nr + noise[j + 1]
        vl, vr = al * (1.0 + nl), ar * (1.0 + nr)
        vs = vl + vr
        sigma = (vr - vl) / vs if vs > 1e-9 or vs < -1e-9 else 0.0
        sigma = -1.0 if sigma < -1.0 else (1.0 if sigma > 1.0 else sigma)
        vl *= 0.97 + 0.1 * sigma
        vr *= 0.97 - 0.1 * sigma
        omega = (vr - vl) * inv_gauge
        v_x, v_y = (vl + vr) * 0.5, neg_icr * omega
        h = omega * dt
        mid = th + 0.5 * h
        c = dt * (1.0 - h * h / 24.0)
        cm, sm = math.cos(mid), math.sin(mid)
        x += c * (v_x * cm - v_y * sm)
        y += c * (v_x * sm + v_y * cm)
        th += h
        t += dt
        history.append((t, x, y, th))
    return round((time.perf_counter() - t0) / steps * 1e6, 3)
