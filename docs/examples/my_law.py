"""My own lateral control law for dozer-tui: steer towards the path in proportion to the lateral
deviation and the heading error, plus the path's curvature as feed-forward.

    curvature = kappa_ahead - k_dev * e - k_heading * psi

Run it from the folder holding this file:

    dozer-tui --batch --laps 2 --controller my_law.py:MyLaw --sessions-dir sessions
"""

import math

from core.controllers import ControlInput, ControlOutput, LawSetup, output_for_kappa


class MyLaw:
    name = "my-law"  # part of the session folder's name
    term_columns = ("my_kappa_fb_1pm",)  # my own samples.csv column: the feedback curvature
    # my gains and their defaults; a config file's [controller.params] table overrides them
    params = {"k_dev_1pm2": 800.0, "k_heading_1pm": 10.0}

    def __init__(self, setup: LawSetup) -> None:
        """Built once per run: read the gains, keep what step needs."""
        self.k_dev = setup.params["k_dev_1pm2"]
        self.k_heading = setup.params["k_heading_1pm"]
        if self.k_dev <= 0 or self.k_heading <= 0:
            raise ValueError("k_dev_1pm2 and k_heading_1pm must be positive")
        c = setup.controller
        self.p_min, self.p_max = c.p_min, c.p_max
        self.feedforward = c.precontrol and c.feedforward
        self.p_of_kappa = setup.p_of_kappa
        self.vmax = setup.max_track_speed_mps

    def gains(self) -> dict:
        """The gains as used, for the session's manifest."""
        return {"k_dev_1pm2": self.k_dev, "k_heading_1pm": self.k_heading}

    def straight_ahead(self, speed_mps: float, kappa: float = 0.0) -> ControlOutput:
        """The command before the first measurement: the path's curvature only."""
        k = kappa if self.feedforward else 0.0
        return self._output(k, k, speed_mps, {})

    def step(self, x: ControlInput) -> ControlOutput:
        """One control cycle: deviation and heading error are positive to the left of the path,
        so a positive feedback turns right (lowers the curvature)."""
        # in a turn the guided point (the prism, ahead of the CG) moves at atan(kappa d) to the
        # body's axis: that much heading error is right, not an error
        psi = x.heading_err_rad + math.atan(x.kappa_1pm * x.guided_offset_m)
        kappa_fb = -(self.k_dev * x.lat_dev_m + self.k_heading * psi)
        kappa_ff = x.kappa_ahead_1pm if self.feedforward else 0.0
        return self._output(kappa_ff + kappa_fb, kappa_ff, x.speed_mps,
                            {"my_kappa_fb_1pm": kappa_fb})

    def _output(self, kappa_cmd: float, kappa_ff: float, speed_mps: float,
                terms: dict) -> ControlOutput:
        # the steering map turns the curvature into p, limited to [p_min, p_max]
        return output_for_kappa(kappa_cmd, kappa_ff, speed_mps, self.p_of_kappa, self.p_min,
                                self.p_max, self.vmax, terms)
