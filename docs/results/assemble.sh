#!/usr/bin/env bash
# Assemble docs/RESULTS.md from the per-area sources in docs/results/.
set -euo pipefail
cd "$(dirname "$0")/../.."
{
  echo "# semreg results"
  echo
  echo "The latest benchmark and experiment tables, each with the command that produced it,"
  echo "assembled from the per-area sources in \`docs/results/\` (edit those, then \`make results\`)."
  echo "Only headings, commands and tables are kept here; what each table shows, and which targets"
  echo "it meets, is in the area's page. All numbers were measured on the project's 2-core CPU"
  echo "machine (no GPU), usually shared with other jobs, so absolute timings are pessimistic and"
  echo "the ratios measured within one run are the numbers to compare."
  echo
  echo "| area | source |"
  echo "| --- | --- |"
  for f in sim explore data classify mapper maps localization online evaluation ros reliability; do
    [ -f docs/results/$f.md ] && echo "| $f | [docs/results/$f.md](results/$f.md) |"
  done
  for f in sim explore data classify mapper maps localization online evaluation ros reliability; do
    [ -f docs/results/$f.md ] || continue
    echo
    # Headings (demoted one level so the areas nest under this page's title), commands and
    # tables only: the prose that reads them (targets met or not, causes) stays in the area
    # page, linked under its title, so this page stays a compact index of current numbers.
    awk -v src="results/$f.md" '
      /^```/ { code = !code; print; blank = 0; next }
      code { print; next }
      /^#/ { print "#" $0; if (!linked) { print ""; print "Discussion: [" src "](" src ")."; linked = 1 }; blank = 0; next }
      /^\|/ { print; blank = 0; next }
      /^[[:space:]]*$/ { if (!blank) print ""; blank = 1; next }
    ' docs/results/$f.md
  done
} > docs/RESULTS.md
