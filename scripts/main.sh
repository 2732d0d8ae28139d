#!/usr/bin/env bash
# Set up, then run the main job on the paper's parameters: verify the print, generate the model, simulate
# Section 6, find the control rates the paper's gains need, and export a designed C controller that is
# proved in the loop (its example must balance the robot, on the host and on an emulated Cortex-M4F).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
enuvo=.venv/bin/enuvo-gen
$enuvo verify
$enuvo generate
mkdir -p out
for fig in fig3 fig4 fig5 fig6; do
  $enuvo simulate "$fig" --plot "out/$fig.png"
done
$enuvo rates
$enuvo rates --hardware                 # the lowest rate for the declared [hardware] (lqg design)
$enuvo design --out out/design.toml
$enuvo design --mode lqg                # the default export's design: bound ratio, every 10-minute condition
# export-c refuses to replace a folder holding files it did not write (make's build products): clean first
[ -f out/firmware/Makefile ] && make -s -C out/firmware clean
$enuvo export-c --out out/firmware
make -s -C out/firmware run
if command -v qemu-system-arm >/dev/null && command -v arm-none-eabi-gcc >/dev/null; then
  make -s -C out/firmware run-qemu
fi
echo "plots, design and firmware in out/; generated sources in generated/; report in generated/derivation_report.md"
