#!/usr/bin/env bash
# The learner's update rate inside a real run fed by 8 actors and 2 experts, against the same
# learner binary trained on the very transitions that run recorded, replayed from the file
# (`launcher replay`: one feeder, no actors, no experts, so the learner alone sets the pace).
# Same machine, same binaries, one after the other. The question it answers: does a crowd of
# producers on the same cores slow the learner down? (Issue "lose nothing": within 15 %.)
#
#   make build && bash scripts/bench-learner-load.sh          # STEPS=20000 each, ~5 min
#
# It prints, per run, the median and the interquartile range of `updates_per_s` over the
# learner.csv rows once learning has started (the status is written once a second), the
# published/accepted counts, and the ratio of the medians. Run it on an otherwise idle machine.
set -euo pipefail

BIN=${BIN:-target/release}
STEPS=${STEPS:-20000}
[[ -x "$BIN/launcher" ]] || { echo "no $BIN/launcher: run 'make build' first (or set BIN)" >&2; exit 2; }
root=$(mktemp -d "${TMPDIR:-/tmp}/mpcnav-load.XXXXXX")
trap 'rm -rf "$root"' EXIT

# median and quartiles of updates_per_s over the rows with updates > 0, skipping the first
# row after learning starts (its interval straddles the start)
rate() {
    awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) col[$i] = i; next }
             $col["updates"] > 0 { if (seen++) print $col["updates_per_s"] }' "$1" |
        sort -g | awk '{ v[NR] = $1 } END {
            if (NR == 0) { print "nan nan nan 0"; exit }
            printf "%.1f %.1f %.1f %d\n", v[int((NR + 1) / 2)], v[int(NR / 4) + 1], v[int(3 * NR / 4) + 1], NR }'
}

run() {
    local name=$1
    shift
    local started=$SECONDS
    "$BIN/launcher" "$@" --no-eval --runs-root "$root/$name" >"$root/$name.out" 2>&1 ||
        { echo "$name: launcher failed, output:" >&2; tail -20 "$root/$name.out" >&2; exit 1; }
    local csv
    csv=$(ls "$root/$name"/*/learner.csv)
    read -r median q1 q3 rows < <(rate "$csv")
    printf '%-28s %8s updates/s (IQR %s-%s, %d rows), %d s\n' "$name ($*)" "$median" "$q1" "$q3" "$rows" $((SECONDS - started)) >&2
    echo "$median"
}

echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores; commit $(git rev-parse --short HEAD 2>/dev/null || echo '?'); $STEPS env steps each"
eight=$(run eight-actors --steps "$STEPS" --actors 8 --experts 2 --record rec.mcap)
recording=$(ls "$root"/eight-actors/*/rec.mcap)
alone=$(run standalone replay --mcap "$recording")
awk -v a="$alone" -v b="$eight" 'BEGIN { printf "8 actors + 2 experts / standalone: %.3f (%.1f %% slower)\n", b / a, 100 * (1 - b / a) }'
