"""Offline screen of `[filter]` variants on recorded simulated sessions (docs/estimation.md, what
the model misses): each variant replayed over every session, with the estimate's error across
the path at the command time and at the epoch against the simulator's truth, the innovations'
negative log-likelihood per update and their mean NIS. No closed loop: the commands are the
recorded ones (a variant's effect in the loop needs `--batch` runs with `--config`).

    python -m tools.filter_terms SESSION... --variant NAME:KEY=VALUE,KEY=VALUE ...

A variant without values (`shipped:`) replays each session with its own settings.
"""

from __future__ import annotations

import argparse

import numpy as np

from core.estimation import load_recording, negative_log_likelihood, replay, truth_errors
from core.estimation.replay import innovation_stats


def parse_variant(text: str) -> tuple[str, dict[str, float]]:
    name, _, pairs = text.partition(":")
    values = {}
    for item in filter(None, pairs.split(",")):
        key, _, value = item.partition("=")
        values[key.strip()] = float(value)
    return name, values


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sessions", nargs="+", metavar="SESSION")
    parser.add_argument("--variant", action="append", type=parse_variant, required=True,
                        metavar="NAME:KEY=VALUE,...")
    args = parser.parse_args(argv)
    recordings = [load_recording(path) for path in args.sessions]
    print(f"{'variant':<24} {'command [mm]':>12} {'epoch [mm]':>10} {'NLL/update':>11} "
          f"{'mean NIS':>8}")
    for name, values in args.variant:
        recs = [r.with_filter(**values) if values else r for r in recordings]
        results = [replay(r) for r in recs]
        errors = [truth_errors(res) for res in results]
        if any(e is None for e in errors):
            raise SystemExit("filter_terms: a session has no truth (not simulated?)")
        nll, updates = negative_log_likelihood(recs)
        stats = innovation_stats(results)
        command = np.mean([e["command"]["rms_across_mm"] for e in errors])
        epoch = np.mean([e["epoch"]["rms_across_mm"] for e in errors])
        print(f"{name:<24} {command:12.4f} {epoch:10.4f} {nll / updates:11.4f} "
              f"{stats['mean_nis']:8.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
