#!/bin/sh
# Retune the shipped laws with the filter's process noise (issue 23): a calibration per profile
# fitted on the simulator with seed 99, `dozer-tui tune` on the training seeds 1-3 (4 laps, lap 1
# out, true total RMS), then every tuned snippet on the held-out seeds 11-13, 21, 22.
#
#   sh tools/retune.sh [OUT_DIR] [BUDGET]     (default /tmp/retune, 30 evaluations)
#
# Each tune is about BUDGET x 3 runs of 2.5 s on an idle core. The snippets (OUT/LAW-PROFILE.toml)
# hold the tuned [controller.*] and [filter] values and the command that made them; copy the
# chosen ones into core/config.py: CALIBRATED (the settings for calibrated runs, per profile).
set -e
OUT=${1:-/tmp/retune}
BUDGET=${2:-30}
mkdir -p "$OUT"
for profile in nominal stress; do
    dozer-tui calibration run --sim-profile "$profile" --seed 99 --name "sim-$profile-s99" \
        --sessions-dir "$OUT/sessions" > "$OUT/calibration-$profile.txt"
    for law in pid lqr preview stanley pure-pursuit; do
        dozer-tui tune --controller "$law" --sim-profile "$profile" \
            --calibration "$OUT/sessions/calibrations/sim-$profile-s99.json" \
            --train-seeds 1-3 --test-seeds 11-13 --budget "$BUDGET" --objective true --jobs 1 \
            --out "$OUT/$law-$profile.toml" --sessions-dir "$OUT/sessions" > "$OUT/$law-$profile.txt"
        python -m tools.tune_controllers "$law" "$profile" '{}' --config "$OUT/$law-$profile.toml" \
            --seeds 11,12,13,21,22 --laps 4 --calibrated > "$OUT/$law-$profile-held-out.txt"
    done
done
