#!/usr/bin/env bash
# Issue 17: method dyn on a classic phantom finger (one τ) must find one lag cluster and
# predict as the lag model does. Its pixel-lag selection once split the one τ of classic P00
# into three nearly equal ones and the filter diverged (RMS 1e140 N).
#   dyn_single_tau.sh NAILFORCE NAILFORCE_PHANTOM
set -euo pipefail
N=$1; P=$2
W=$(mktemp -d); trap 'rm -rf "$W"' EXIT
"$P" -q -o "$W/c" --family classic --subject 0 --seed 8000 --trajectory cartesian --points 1000 --force
"$P" -q -o "$W/h" --family classic --subject 0 --seed 9000 --trajectory random --points 100 --force
for m in lag dyn; do "$N" fit -q "$W/c" -o "$W/$m.h5" --method "$m" > /dev/null; done
rms() { "$N" validate -q "$W/$1.h5" "$W/h" --json | python3 -c 'import json,sys; j=json.load(sys.stdin); print(" ".join("%.6f" % j["rms_" + a] for a in ("fx", "fy", "fz")))'; }
lag=$(rms lag); dyn=$(rms dyn)
echo "lag $lag"; echo "dyn $dyn"
python3 - "$lag" "$dyn" <<'PY'
import sys
lag = [float(x) for x in sys.argv[1].split()]; dyn = [float(x) for x in sys.argv[2].split()]
bad = [a for a, l, d in zip("xyz", lag, dyn) if not d <= 1.15 * l + 0.01]
if bad: sys.exit("dyn is worse than lag on f%s: dyn %s, lag %s" % (",".join(bad), dyn, lag))
PY
