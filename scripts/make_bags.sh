#!/usr/bin/env bash
# Regenerate the bundled bags in bags/ (and their true grids) from the plans in config/plans/.
# The simulator is seeded: the same commands give the same messages.
# Usage: scripts/make_bags.sh [PRIOR_SLAM_CLI]   (default: .venv/bin/prior-slam)
set -euo pipefail
cd "$(dirname "$0")/.."
PS="${1:-.venv/bin/prior-slam}"

# The thesis-like arena (3 x 4 m, three rooms), stop-and-read with 3 readings per pose.
"$PS" simulate config/plans/arena.yaml -o bags/arena_3pp --tour --readings-per-pose 3 \
    --seed 1 --force --quiet
# The same drive with 1 reading per pose ("quick exploration").
"$PS" simulate config/plans/arena.yaml -o bags/arena_1pp --tour --readings-per-pose 1 \
    --seed 1 --force --quiet
# The first 16 s of that drive (the robot turns a circle in room A): the end-to-end test's bag.
"$PS" simulate config/plans/arena.yaml -o bags/arena_short --tour --readings-per-pose 1 \
    --seed 1 --duration 16 --force --quiet
# A 12 x 8 m office floor (corridor and seven rooms), 1 reading per pose: a quick pass through
# every room without turning circles, stops 1.5 m apart and within every 120 deg of turning.
"$PS" simulate config/plans/office.yaml -o bags/office_1pp --tour --readings-per-pose 1 \
    --no-spin --stop-spacing 1.5 --stop-angle 120 --seed 2 --force --quiet
du -sh bags
