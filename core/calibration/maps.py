"""Which steering map a calibrated run uses: the PCHIP table through the nodes, or eq. (9) with
the effective gauge fitted to them. `choose_map` decides by cross-validation when the calibration
is fitted (the choice is stored in its file); `steering_maps` gives a run, or a replay of one, the
map its configuration and calibration name.

Why leave one p node out (all repeats of one p at one speed), not one drive: a run commands p
between the driven values, so what matters is how well a map predicts the curvature at a p it was
not given. A drive held out leaves its repeat in the table, and the interpolant would then be
scored on the repeat-to-repeat scatter only. The end nodes of each table are never held out: a
run never goes beyond them (`Calibration.check_covers`), and holding them out would score the
PCHIP's linear extrapolation, which no run uses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..vehicle import KappaOfP, POfKappa, curvature_from_p, ideal_kappa_of_p, ideal_p_of_kappa
from .model import (
    MAP_EQ9,
    MAP_PCHIP,
    MAPS,
    Calibration,
    CalibrationError,
    MapChoice,
    SpeedCurve,
    effective_gauge_of,
    gauge_usable,
)

if TYPE_CHECKING:
    from ..config import Config

MAP_AUTO = "auto"
MAP_SETTINGS = (MAP_AUTO, *MAPS)  # `[calibration] map`
CV_METHOD = ("leave one p node out (all repeats of one p at one speed; the tables' end nodes "
             "kept), residuals weighted by 1/SE^2")
MIN_CV_NODES = 3  # fewer held-out nodes give no standard error of the comparison


def cross_validated_residuals(curves: Sequence[SpeedCurve]) -> tuple[dict, np.ndarray]:
    """Each map's held-out residual [1/m] (predicted minus measured curvature) at every inner
    node with a finite standard error, and the nodes' weights 1/SE^2. eq. (9)'s gauge is refitted
    without the node (`effective_gauge_of`); its residuals are NaN where that fit fails."""
    res: dict[str, list[float]] = {name: [] for name in MAPS}
    weights: list[float] = []
    curves = tuple(curves)
    for ci, curve in enumerate(curves):
        for i in range(1, len(curve.points) - 1):
            node = curve.points[i]
            if not (node.sigma_kappa > 0 and math.isfinite(node.sigma_kappa)):
                continue
            rest = SpeedCurve(curve.speed_mps, curve.points[:i] + curve.points[i + 1:],
                              curve.extrapolation)
            others = curves[:ci] + (rest,) + curves[ci + 1:]
            gauge_m, _ = effective_gauge_of(others)
            eq9 = curvature_from_p(node.p, gauge_m) if gauge_usable(gauge_m) else math.nan
            res[MAP_EQ9].append(eq9 - node.kappa)
            res[MAP_PCHIP].append(float(rest.kappa_of_p(node.p)) - node.kappa)
            weights.append(1.0 / node.sigma_kappa ** 2)
    return {name: np.array(r) for name, r in res.items()}, np.array(weights)


def choose_map(curves: Sequence[SpeedCurve]) -> MapChoice:
    """The map with the lower cross-validated error (`cross_validated_residuals`): the weighted
    RMS of the held-out residuals. PCHIP's many free values must earn their place: it is chosen
    only when its error is lower than eq. (9)'s by more than one standard error of the paired
    difference (the one-standard-error rule); otherwise the one-parameter eq. (9) is. PCHIP, the
    table as driven, when eq. (9) cannot be fitted or too few nodes can be held out."""
    curves = tuple(curves)
    gauge_m, _ = effective_gauge_of(curves)
    res, w = cross_validated_residuals(curves)
    n = len(w)
    if not gauge_usable(gauge_m):
        return MapChoice(MAP_PCHIP, {MAP_PCHIP: None, MAP_EQ9: None}, None, n, CV_METHOD,
                         "eq. (9) cannot be fitted to the tables: the PCHIP table as driven")
    if n < MIN_CV_NODES or not np.all(np.isfinite(res[MAP_EQ9])):
        return MapChoice(MAP_PCHIP, {MAP_PCHIP: None, MAP_EQ9: None}, None, n, CV_METHOD,
                         f"{n} inner nodes are too few to cross-validate (at least "
                         f"{MIN_CV_NODES}): the PCHIP table as driven")
    scale = w / w.mean()  # per-node weighted squared errors, their mean the weighted MSE
    sq = {name: scale * r ** 2 for name, r in res.items()}
    mse = {name: float(s.mean()) for name, s in sq.items()}
    err = {name: math.sqrt(m) for name, m in mse.items()}
    diff = sq[MAP_EQ9] - sq[MAP_PCHIP]
    se_diff = float(np.std(diff, ddof=1)) / math.sqrt(n)
    # the standard error of the MSE difference on the RMS scale, near the two errors
    margin = se_diff / (err[MAP_EQ9] + err[MAP_PCHIP]) if err[MAP_EQ9] + err[MAP_PCHIP] else 0.0
    text = (f"cross-validated error eq. (9) {err[MAP_EQ9]:.4f} 1/m, PCHIP {err[MAP_PCHIP]:.4f} "
            f"1/m over {n} held-out nodes")
    if mse[MAP_PCHIP] < mse[MAP_EQ9] - se_diff:
        chosen, why = MAP_PCHIP, (f"{text}: PCHIP is lower by more than one standard error "
                                  f"of the difference ({margin:.4f} 1/m)")
    elif mse[MAP_EQ9] <= mse[MAP_PCHIP]:
        chosen, why = MAP_EQ9, f"{text}: eq. (9) with the fitted gauge {gauge_m:.4f} m is lower"
    else:
        chosen, why = MAP_EQ9, (f"{text}: PCHIP is lower by less than one standard error of "
                                f"the difference ({margin:.4f} 1/m), so the one-parameter "
                                f"eq. (9) with the fitted gauge {gauge_m:.4f} m is kept")
    return MapChoice(chosen, {name: round(e, 6) for name, e in err.items()}, round(margin, 6),
                     n, CV_METHOD, why)


def steering_maps(cfg: Config, cal: Calibration | None) -> tuple[POfKappa, KappaOfP, dict]:
    """The run's p(kappa) and kappa(p) and the manifest's record of them. `cfg` has the
    calibration applied (`apply_calibration`: its gauge in `controller.effective_gauge_m`).

    `[calibration] map`: "auto" takes the calibration's own choice (a file from before the
    choice: its PCHIP table); "pchip" or "eq9" force one. No calibration: the ideal eq. (9) of
    the configured gauge. CalibrationError when eq. (9) is forced on tables it cannot fit."""
    gauge_m = cfg.controller.effective_gauge_m
    ideal = ideal_p_of_kappa(gauge_m), ideal_kappa_of_p(gauge_m)
    if cal is None:
        return (*ideal, {"map": MAP_EQ9, "chosen_by": "no calibration",
                         "reason": f"no calibration: the ideal eq. (9) with the configured "
                                   f"effective gauge {gauge_m} m"})
    choice = cal.map_choice
    setting = cfg.calibration.map
    record: dict = {"cross_validation": choice.record() if choice is not None else None}
    if setting != MAP_AUTO:
        name = setting
        record.update(chosen_by="config",
                      reason=f"[calibration] map = {setting!r} in the configuration")
    elif choice is not None:
        name = choice.map
        record.update(chosen_by="cross-validation", reason=choice.reason)
    else:
        name = MAP_PCHIP
        record.update(chosen_by="calibration file",
                      reason="the calibration file is from before the map choice: its PCHIP "
                             "table, as its runs had it")
    if name == MAP_EQ9:
        fitted_m, _ = cal.effective_gauge()
        if not gauge_usable(fitted_m):
            raise CalibrationError(f"calibration '{cal.name}': eq. (9) cannot be fitted to its "
                                   f"tables, so [calibration] map = \"eq9\" cannot be used; "
                                   f"set it to \"auto\" or \"pchip\"")
        return (*ideal, {"map": MAP_EQ9, "effective_gauge_m": gauge_m, **record})
    return cal.p_of_kappa, cal.kappa_of_p, {"map": MAP_PCHIP, **record}
