"""`dozer-tui filter fit SESSION...`: the Kalman filter's noise fitted by maximum likelihood of
the innovations over replays of recorded sessions (core.estimation.noise_fit), each value with
its uncertainty, written as a `[filter]` table for --config. Never imports textual.
"""

from __future__ import annotations

import math
from pathlib import Path

from core.interfaces import ConfigError

from ..recordings import add_recording_arguments, load_recordings

# the terms that earned their place on the simulator (docs/estimation.md); skid and coloured
# only on request
DEFAULT_TERMS = ("lag", "slip")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "filter", help="the Kalman filter learned from recorded sessions (filter fit)",
        description="The Kalman filter's settings from what a lab records.")
    sub = parser.add_subparsers(dest="filter_command", metavar="ACTION", required=True)
    text = ("fit the filter's measurement and process noise by maximum likelihood of the "
            "innovations over replays of sessions; write a [filter] table for --config")
    fit = sub.add_parser("fit", help=text, description=text + ". Uses the positions and the "
                         "commands only (never a simulator's truth); sessions without the "
                         "filter are replayed with it.")
    add_recording_arguments(
        fit, config_help="settings over the sessions' own before the fit (its [filter] values "
                         "are the start)",
        calibration_help="steering calibration for the filter's motion model instead of the "
                         "sessions' own")
    fit.add_argument("paths", nargs="+", metavar="SESSION", help="session folders or names")
    fit.add_argument("--out", metavar="FILE.toml", default="filter-fit.toml",
                     help="where the [filter] table goes (default filter-fit.toml)")
    fit.add_argument("--keys", metavar="KEY,KEY",
                     help="the [filter] values to fit (default: sigma_meas_m, sigma_cross_m, "
                          "sigma_speed_rel, sigma_omega_base_radps, sigma_omega_rel)")
    fit.add_argument("--write", metavar="KEY,KEY",
                     help="the fitted values written to the table (default: all fitted); e.g. "
                          "sigma_meas_m,sigma_cross_m,model_lag_s,slip_mean keeps the configured "
                          "process noise, which the shipped laws were tuned with "
                          "(docs/estimation.md)")
    fit.add_argument("--terms", metavar="TERM,TERM",
                     help="the model's terms tested one at a time, each kept if it earns its "
                          "place (likelihood-ratio test): lag (model_lag_s), slip (slip_mean), "
                          "skid (icr_shift_m), coloured (omega_bias_corr_s, "
                          "sigma_omega_bias_radps); 'none' for none (default: "
                          f"{','.join(DEFAULT_TERMS)}, without the lag when every session ran "
                          "through a calibration that identified it)")
    fit.add_argument("--no-lag", action="store_true",
                     help="leave the lag out of --terms (a calibration identifies it already)")
    fit.add_argument("--max-iter", type=int, default=60, metavar="N",
                     help="optimizer iterations per fit (default 60)")
    fit.set_defaults(func=handler)


def handler(args) -> int:
    from core.estimation import FIT_KEYS, TERMS, fit_noise
    from core.files import atomic_write_text

    if args.max_iter < 1:
        raise ConfigError(f"--max-iter must be at least 1, got {args.max_iter}")
    keys = tuple(k.strip() for k in args.keys.split(",") if k.strip()) if args.keys else FIT_KEYS
    write = tuple(k.strip() for k in args.write.split(",") if k.strip()) if args.write else None
    given = args.terms is not None
    terms = tuple(t.strip() for t in (args.terms if given else ",".join(DEFAULT_TERMS)).split(",")
                  if t.strip() and t.strip() != "none")
    unknown = [t for t in terms if t not in TERMS]
    if unknown:
        raise ConfigError(f"--terms {', '.join(unknown)}: unknown (known: {', '.join(TERMS)})")
    if args.no_lag:
        terms = tuple(t for t in terms if t != "lag")
    fittable = set(keys).union(*(TERMS[t] for t in terms))
    if write is not None and not set(write) <= fittable:
        raise ConfigError(f"--write {', '.join(sorted(set(write) - fittable))}: not fitted "
                          f"(fitted: {', '.join(sorted(fittable))})")
    recordings = load_recordings(args, args.paths, require_filter=False)
    print(f"filter fit: {', '.join(keys)} over {len(recordings)} session(s)", flush=True)
    if not given and "lag" in terms and all(r.lag_identified for r in recordings):
        # the calibration's drive starts measured it; fitted here it takes up what the model
        # misses, and the laws, whose model it is too, track worse (docs/estimation.md)
        terms = tuple(t for t in terms if t != "lag")
        print("  lag: each session's calibration identified it, so it is kept (--terms lag "
              "tests it anyway)", flush=True)
    fit = fit_noise(recordings, keys, terms=terms, max_iter=args.max_iter,
                    progress=lambda msg: print(f"  {msg}", flush=True))
    print()
    width = max(len(k) for k in fit.keys)
    print(f"{'value':<{width}}  {'start':>10}  {'fitted':>10}  {'+-':>9}")
    for key in fit.keys:
        s = fit.sigma[key]
        err = "bound" if key in fit.at_bound else (f"{s:9.2g}" if math.isfinite(s) else "-")
        print(f"{key:<{width}}  {fit.start[key]:10.4g}  {fit.values[key]:10.4g}  {err:>9}")
    if fit.conditional:
        print("(+- with the other values held: the likelihood is flat or curved the other way in "
              "some combination of them, so no joint uncertainty)")
    print()
    for label, st in (("before", fit.stats_before), ("after", fit.stats_after)):
        print(f"{label:<6} mean NIS {st['mean_nis']:.3f} (expected 2), outside the 95 % band "
              f"{100 * st['outside_95']:.1f} % (expected 5 %), RMS along / across the line of "
              f"sight {st['rms_los_mm']:.3f} / {st['rms_cross_mm']:.3f} mm (expected "
              f"{st['predicted_los_mm']:.3f} / {st['predicted_cross_mm']:.3f})")
    print(f"negative log-likelihood {fit.nll_start:.1f} -> {fit.nll:.1f} over {fit.updates} "
          f"updates, {fit.evaluations} replays of each session")
    if write is not None:
        for key in (k for k in write if k not in fit.values):
            print(f"{key} left out of the table: it did not earn its place")
        write = tuple(k for k in write if k in fit.values)
    out = Path(args.out)
    try:
        atomic_write_text(out, fit.toml(write))
    except OSError as exc:
        raise ConfigError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(f"wrote {out} (use it with --config)")
    return 0
