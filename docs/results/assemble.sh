#!/usr/bin/env bash
# Assemble docs/RESULTS.md from the per-area sources in docs/results/.
set -euo pipefail
cd "$(dirname "$0")/../.."
{
  echo "# semreg results"
  echo
  echo "The latest benchmark and experiment tables, each with the command that produced it. This file"
  echo "is assembled from the per-area sources in \`docs/results/\` (edit those, then re-assemble);"
  echo "all numbers were measured on the project's 2-core CPU machine (no GPU), usually shared with"
  echo "other jobs, so absolute timings are pessimistic and the ratios measured within one run are"
  echo "the numbers to compare."
  echo
  echo "| area | source |"
  echo "| --- | --- |"
  for f in sim explore data classify mapper maps localization online evaluation ros reliability; do
    [ -f docs/results/$f.md ] && echo "| $f | [docs/results/$f.md](results/$f.md) |"
  done
  for f in sim explore data classify mapper maps localization online evaluation ros reliability; do
    [ -f docs/results/$f.md ] || continue
    echo
    # Demote every heading one level so the areas nest under this page's title.
    awk '/^```/{code=!code} !code && /^#/{print "#" $0; next} {print}' docs/results/$f.md
  done
} > docs/RESULTS.md
