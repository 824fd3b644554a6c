#!/usr/bin/env bash
# scripts/check-layers: passes on the tree, and fails on a tree that adds an upward, a
# sideways or a forbidden include, or whose baseline names an include that is gone.
set -euo pipefail
src=$(cd "$(dirname "$0")/../.." && pwd)
check="$src/scripts/check-layers"

out=$(python3 "$check" --root "$src") || { echo "$out"; echo "FAIL: the tree has a new layer violation"; exit 1; }
echo "$out" | tail -1

work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
fresh() {  # a minimal tree with the real layer map and baseline
  rm -rf "$work/t"; mkdir -p "$work/t/scripts" "$work/t/estimator" "$work/t/drivers/force" \
    "$work/t/daemon/runtime" "$work/t/daemon/sim" "$work/t/control/safety"
  cp "$src/scripts/layers.txt" "$work/t/scripts/"
  : > "$work/t/scripts/layers-baseline.txt"
  echo '#include "common/error.h"' > "$work/t/drivers/force/a.cpp"
}
expect_fail() {  # $1 what, $2 text the message must hold
  local rc=0 msg
  msg=$(python3 "$check" --root "$work/t") || rc=$?
  if [ "$rc" -ne 1 ] || ! grep -q -- "$2" <<<"$msg"; then
    echo "FAIL: $1: rc=$rc"; echo "$msg"; exit 1
  fi
  echo "ok: $1"
}

fresh
python3 "$check" --root "$work/t" >/dev/null || { echo "FAIL: a clean tree is refused"; exit 1; }
echo "ok: a downward include passes"

fresh; echo '#include "daemon/runtime/daemon.h"' >> "$work/t/estimator/x.cpp"
expect_fail "upward include" "estimator/x.cpp (layer estimator, rank 2) includes daemon/runtime/daemon.h (layer runtime, rank 8): upward"

fresh; echo '#include "drivers/camera/camera.h"' >> "$work/t/drivers/force/b.cpp"
expect_fail "sideways include" "drivers/force/b.cpp (layer force, rank 4) includes drivers/camera/camera.h (layer camera, rank 4): sideways"

fresh; echo '#include "daemon/sim/sim_rig.h"' >> "$work/t/daemon/runtime/c.cpp"
expect_fail "forbidden include" "daemon/runtime/c.cpp (layer runtime, rank 8) includes daemon/sim/sim_rig.h (layer sim, rank 7): forbidden"

fresh; echo '#include "control/controller.h"' >> "$work/t/control/safety/supervisor.cpp"
expect_fail "supervisor includes the controller" "control/safety/supervisor.cpp (layer safety, rank 5) includes control/controller.h (layer control, rank 6): forbidden"

fresh; echo '#include "daemon/runtime/daemon.h"' >> "$work/t/estimator/x.cpp"
echo 'estimator/x.cpp -> daemon/runtime/daemon.h' > "$work/t/scripts/layers-baseline.txt"
python3 "$check" --root "$work/t" >/dev/null || { echo "FAIL: a baselined edge is refused"; exit 1; }
echo "ok: a baselined violation passes"
rm "$work/t/estimator/x.cpp"
expect_fail "stale baseline line" "layers-baseline.txt:1: 'estimator/x.cpp -> daemon/runtime/daemon.h' no longer exists"

fresh; mkdir -p "$work/t/daemon/newthing"; echo '' > "$work/t/daemon/newthing/d.cpp"
expect_fail "file in no layer" "daemon/newthing/d.cpp: in no layer"
echo "check-layers: all cases passed"
