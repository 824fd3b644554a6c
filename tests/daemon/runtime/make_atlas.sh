#!/usr/bin/env bash
# Test fixture: a small direction atlas (docs/direction.md) for the sim rig's phantom
# population (seed 0), built by the real tools from direction-mode phantom sessions of
# subjects 0..2 (subject 0 is the sim rig's finger). N = 20 so it builds in seconds.
# Usage: make_atlas.sh NAILFORCE PHANTOM OUTDIR
set -euo pipefail
nf=$1 phantom=$2 out=$3
mkdir -p "$out"
sessions=()
for s in 0 1 2; do
  "$phantom" -q -o "$out/dir$s" --subject "$s" --seed $((21 + s)) --directions --recordings 4 --per-class 2 --force
  sessions+=("$out/dir$s")
done
"$nf" atlas build -q "${sessions[@]}" -o "$out/atlas.h5" --resolution 20  # written as a temporary, then renamed
rm -rf "${sessions[@]}"
