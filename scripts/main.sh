#!/usr/bin/env bash
# Set up, then run the main job on the paper's parameters: verify, generate, simulate Section 6.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
.venv/bin/enuvo-gen verify
.venv/bin/enuvo-gen generate
mkdir -p out
for fig in fig3 fig4 fig5 fig6; do
  .venv/bin/enuvo-gen simulate "$fig" --plot "out/$fig.png"
done
echo "plots in out/; generated sources in generated/; report in generated/derivation_report.md"
